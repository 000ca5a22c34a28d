"""MP3-BB learns reach (sparse reward) on a CI-sized budget.

Untrained, the policy's mean head (gain 0.01) outputs ~0, i.e. a ProDMP goal at the start
configuration: the rod tip stays at least 10 cm (the goal box's nearest corner) from every goal,
so no evaluation episode can succeed (success needs <= 2 cm). Measured on the same 20 fixed
evaluation contexts, the trained policy must solve at least 3 of them (it solves 4 at this seed).
"""

from trpl_ros.sim.mp3_wiring import build_trainer
from trpl_ros.learning.mp3_config import load_mp3_config


def test_mp3bb_reach_success_rises_well_above_the_untrained_policy(tmp_path):
    cfg = load_mp3_config("config/experiments/mp3bb_reach.yaml", [
        "task.overrides={horizon: 50, control_dt_s: 0.02}", "trainer.iterations=20", "trainer.eval_every=0",
        f"trainer.out_dir={tmp_path}"])
    trainer = build_trainer(cfg, default_callbacks=False)
    before = trainer.evaluate()
    assert before["eval/success_rate"] == 0.0
    assert before["eval/final_position_error_m"] >= 0.09
    after = trainer.train()
    trainer.close()
    assert after["eval/success_rate"] >= 0.15
    assert after["eval/final_position_error_m"] < 0.5 * before["eval/final_position_error_m"]
