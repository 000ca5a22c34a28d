"""Checkpoints under faults (issue 20, item 4): truncated, bit-flipped and foreign files are refused
with a one-line ``CheckpointError`` naming the file; a process killed mid-save leaves a complete
``latest``.

Run as a script (``python test/learning/test_checkpoint_faults.py``) for the census: how many
corruptions of each kind were tried and how each was detected.
"""

from __future__ import annotations

import collections
import hashlib
import json
import random
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save as save_tensor_bytes
from safetensors.torch import save_file

from trpl_ros.learning.checkpoint import (DIGEST_KEY, FORMAT, CheckpointError, checkpoint_from_bytes, load_checkpoint,
                                          read_meta, save_checkpoint, tensors_digest)
from trpl_ros.learning.config import PolicyConfig
from trpl_ros.learning.mp3_config import MPConfig
from trpl_ros.learning.mp3_skill import load_skill, skill_bytes, skill_meta
from trpl_ros.learning.policy import GaussianPolicy

torch.set_num_threads(1)
REPO_ROOT = Path(__file__).resolve().parents[2]


# ---- fixtures -----------------------------------------------------------------------------------

def _tensors() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {"policy/trunk.0.weight": torch.randn(16, 8, generator=g),
            "policy/trunk.0.bias": torch.randn(16, generator=g),
            "stats/var": torch.rand(4, generator=g, dtype=torch.float64), "step": torch.tensor(5),
            "mask": torch.tensor([True, False, True]),
            "rng": torch.randint(0, 255, (12,), generator=g, dtype=torch.uint8)}


META = {"iteration": 7, "env_steps": 12345, "note": "caf\u00e9",
        "config": {"env": {"id": "trpl_ros/PointMass-v0"}, "lr": 3e-4, "hidden": [16, 16], "flag": True, "none": None}}


def _skill_payload() -> tuple[bytes, GaussianPolicy]:
    """A ``/learner/policy`` payload of a tiny MP3 skill (ProDMP, 4 basis: 35 outputs)."""
    torch.manual_seed(0)
    pcfg = PolicyConfig(hidden=[8])
    policy = GaussianPolicy(10, 35, pcfg.hidden, pcfg.activation, pcfg.cov_type, pcfg.contextual_std,
                            pcfg.init_std, pcfg.min_std, pcfg.normalize_obs, pcfg.obs_clip)
    skill = skill_meta("reach_dense", {}, 50, 0.02, 10, True, False, True, MPConfig(), policy, pcfg)
    return skill_bytes(policy, {"iteration": 4, "skill": skill}), policy


def _string_span(data: bytes, key: bytes, start: int) -> range:
    """Bytes of the JSON string value of ``key`` (escaped, without its quotes) in a header."""
    i = begin = data.index(b'"' + key + b'":"', start) + len(key) + 4
    while data[i:i + 1] != b'"':
        i += 2 if data[i:i + 1] == b"\\" else 1
    return range(begin, i)


def _regions(data: bytes) -> dict[str, range]:
    """Byte ranges of a sealed safetensors file: length prefix, the two metadata strings, the
    rest of the header JSON (tensor index, keys, padding), tensor data."""
    n = int.from_bytes(data[:8], "little")
    return {"length prefix": range(0, 8), "header: trpl_ros metadata string": _string_span(data, b"trpl_ros", 8),
            "header: trpl_ros.sha256 digest string": _string_span(data, DIGEST_KEY.encode(), 8),
            "header: other JSON": range(8, 8 + n), "tensor data": range(8 + n, len(data))}


def _region_of(regions: dict[str, range], offset: int) -> str:
    return next(name for name, r in regions.items() if offset in r)  # strings before the other JSON


def _how(message: str) -> str:
    """Which check refused the file, from the message."""
    for fragment, how in (("not a readable safetensors", "safetensors parser"),
                          ("tensor data is damaged", "safetensors parser"),
                          ("metadata does not match its SHA-256", "metadata digest"),
                          ("tensor data does not match its SHA-256", "tensor digest"),
                          ("metadata is not valid JSON", "metadata JSON"),
                          ("metadata says 'integrity'", "digest entries"),
                          ("unknown integrity", "digest entries"),
                          ("malformed 'trpl_ros.sha256'", "digest entries"),
                          ("'trpl_ros.sha256' without", "digest entries"),
                          ("not a trpl_ros checkpoint", "metadata key"),
                          ("foreign format", "format tag")):
        if fragment in message:
            return how
    raise AssertionError(f"unclassified refusal: {message}")


def _refused(load, where: str) -> str:
    """Call ``load``; assert a one-line CheckpointError naming ``where``; return how it was caught."""
    with pytest.raises(CheckpointError) as err:
        load()
    message = str(err.value)
    assert where in message and "\n" not in message, message
    return _how(message)


def _flip(data: bytes, offset: int, bit: int) -> bytes:
    b = bytearray(data)
    b[offset] ^= 1 << bit
    return bytes(b)


# ---- corruption census --------------------------------------------------------------------------

def _file_faults(tmp: Path, census: collections.Counter, seed: int = 0) -> None:
    """Truncations and bit flips of a checkpoint file, each loaded through ``load_checkpoint``."""
    good = save_checkpoint(tmp / "good.safetensors", _tensors(), META)
    data = good.read_bytes()
    regions = _regions(data)
    n = int.from_bytes(data[:8], "little")
    bad = tmp / "bad.safetensors"
    rng = random.Random(seed)
    cuts = {0, 1, 7, 8, 9, 8 + n // 2, 8 + n - 1, 8 + n, 8 + n + 1, (8 + n + len(data)) // 2, len(data) - 1,
            *rng.sample(range(len(data)), 40)}
    for cut in sorted(cuts):
        bad.write_bytes(data[:cut])
        how = _refused(lambda: load_checkpoint(bad), str(bad))
        census[("file: truncated", _region_of(regions, cut), how)] += 1
    bad.write_bytes(data + b"\x00")
    census[("file: one byte appended", "end", _refused(lambda: load_checkpoint(bad), str(bad)))] += 1
    positions = [(o, b) for o in regions["length prefix"] for b in range(8)]  # every bit of the prefix
    strings = set(regions["header: trpl_ros metadata string"]) | set(regions["header: trpl_ros.sha256 digest string"])
    for name in ("header: trpl_ros metadata string", "header: trpl_ros.sha256 digest string", "header: other JSON",
                 "tensor data"):
        r = [o for o in regions[name] if name != "header: other JSON" or o not in strings]
        positions += [(rng.choice(r), rng.randrange(8)) for _ in range(60)]
    for offset, bit in positions:
        bad.write_bytes(_flip(data, offset, bit))
        how = _refused(lambda: load_checkpoint(bad), str(bad))
        census[("file: bit flip", _region_of(regions, offset), how)] += 1


def _payload_faults(census: collections.Counter) -> None:
    """Every single-bit flip and every truncation of a ``/learner/policy`` payload."""
    payload, _ = _skill_payload()
    regions = _regions(payload)
    for cut in range(len(payload)):
        how = _refused(lambda: load_skill(payload[:cut]), "payload")
        census[("payload: truncated", _region_of(regions, cut), how)] += 1
    for offset in range(len(payload)):
        for bit in range(8):
            flipped = _flip(payload, offset, bit)
            how = _refused(lambda: checkpoint_from_bytes(flipped), "payload")
            census[("payload: bit flip", _region_of(regions, offset), how)] += 1


def _foreign_files(tmp: Path) -> dict[str, Path]:
    files = {}

    def put(name: str, data: bytes) -> None:
        files[name] = tmp / f"foreign_{len(files)}.safetensors"
        files[name].write_bytes(data)

    put("empty file", b"")
    put("random bytes (64)", random.Random(1).randbytes(64))
    put("random bytes (4096)", random.Random(2).randbytes(4096))
    put("zeros", b"\x00" * 64)
    put("JSON file", json.dumps({"iteration": 3, "format": FORMAT}).encode())
    put("text file", b"not a checkpoint\n" * 10)
    zip_path = tmp / "archive.zip"
    with zipfile.ZipFile(zip_path, "w") as z:
        z.writestr("data.pkl", b"\x80\x04K\x01.")  # a pickle we never unpickle
    put("zip (torch.save-like)", zip_path.read_bytes())
    put("safetensors, no metadata", save_tensor_bytes({"w": torch.zeros(2)}))
    put("safetensors, other metadata", save_tensor_bytes({"w": torch.zeros(2)}, metadata={"format": "pt"}))
    put("safetensors, trpl_ros not JSON", save_tensor_bytes({"w": torch.zeros(2)}, metadata={"trpl_ros": "{oops"}))
    put("safetensors, trpl_ros a list", save_tensor_bytes({"w": torch.zeros(2)}, metadata={"trpl_ros": "[1, 2]"}))
    put("safetensors, other format tag",
        save_tensor_bytes({"w": torch.zeros(2)}, metadata={"trpl_ros": json.dumps({"format": "other/1"})}))
    put("safetensors, digest tag without digest", save_tensor_bytes(
        {"w": torch.zeros(2)}, metadata={"trpl_ros": json.dumps({"format": FORMAT, "integrity": "sha256/1"})}))
    return files


def _foreign_faults(tmp: Path, census: collections.Counter) -> int:
    """Each foreign file as a checkpoint and as a payload; returns how many cases."""
    files = _foreign_files(tmp)
    for name, path in files.items():
        census[("file: foreign", name, _refused(lambda: load_checkpoint(path), str(path)))] += 1
        data = path.read_bytes()
        census[("payload: foreign", name, _refused(lambda: load_skill(data), "payload"))] += 1
    directory = tmp / "a_directory.safetensors"
    directory.mkdir()
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(directory)
    census[("file: foreign", "a directory", "no such file")] += 1
    return 2 * len(files) + 1


# ---- tests --------------------------------------------------------------------------------------

def test_intact_file_and_payload_load_and_carry_the_digest(tmp_path):
    path = save_checkpoint(tmp_path / "c.safetensors", _tensors(), META)
    tensors, meta = load_checkpoint(path)
    for key, value in _tensors().items():
        assert torch.equal(tensors[key], value)
    assert meta["integrity"] == "sha256/1" and {k: meta[k] for k in META} == META and read_meta(path) == meta
    with safe_open(str(path), framework="pt") as f:
        assert set(json.loads(f.metadata()[DIGEST_KEY])) == {"meta", "tensors"}
    payload, policy = _skill_payload()
    skill = load_skill(payload)
    assert skill.meta["task"] == "reach_dense" and checkpoint_from_bytes(payload)[1]["iteration"] == 4
    for key, value in policy.state_dict().items():
        assert torch.equal(skill.policy.state_dict()[key], value)
    # re-saving metadata read from another checkpoint replaces its (now stale) digest
    other = save_checkpoint(tmp_path / "d.safetensors", {"x": torch.zeros(3)}, {**meta, "integrity": "stale"})
    assert load_checkpoint(other)[1]["integrity"] == "sha256/1"


def test_files_written_before_the_digest_still_load_unchecked(tmp_path):
    legacy = tmp_path / "legacy.safetensors"
    old_meta = {"iteration": 3, "format": FORMAT, "version": "0.1.0"}
    save_file(_tensors(), str(legacy), metadata={"trpl_ros": json.dumps(old_meta)})
    tensors, meta = load_checkpoint(legacy)
    assert meta == old_meta and torch.equal(tensors["step"], torch.tensor(5))
    # the documented limit: without a digest, a flip inside tensor data goes unnoticed
    data = legacy.read_bytes()
    legacy.write_bytes(_flip(data, len(data) - 1, 0))
    load_checkpoint(legacy)
    # but a marker without a digest, or a digest without a marker, is corruption, not an old file
    text = json.dumps(old_meta)
    digest = json.dumps({"meta": hashlib.sha256(text.encode()).hexdigest(), "tensors": tensors_digest(_tensors())})
    for header in ({"trpl_ros": json.dumps({**old_meta, "integrity": "sha256/1"})},
                   {"trpl_ros": text, DIGEST_KEY: digest}, {DIGEST_KEY: digest},
                   {"trpl_ros": json.dumps({**old_meta, "integrity": "sha256/1"}), DIGEST_KEY: "[]"}):
        half = tmp_path / "half.safetensors"
        save_file(_tensors(), str(half), metadata=header)
        assert _refused(lambda: load_checkpoint(half), str(half)) == "digest entries"


def test_truncated_and_bit_flipped_files_are_refused_naming_the_path(tmp_path):
    census = collections.Counter()
    _file_faults(tmp_path, census)
    kinds = collections.Counter()
    for (kind, region, _), count in census.items():
        kinds[kind, region] += count
    assert kinds["file: bit flip", "tensor data"] >= 60 and kinds["file: bit flip", "length prefix"] == 64
    assert kinds["file: bit flip", "header: trpl_ros metadata string"] >= 60
    assert kinds["file: bit flip", "header: trpl_ros.sha256 digest string"] >= 60
    assert kinds["file: truncated", "length prefix"] >= 3 and kinds["file: truncated", "tensor data"] >= 3
    # a flip in tensor data parses fine; only the digest catches it
    assert {how for (kind, region, how) in census if kind == "file: bit flip" and region == "tensor data"} == \
        {"tensor digest"}


def test_every_single_bit_flip_and_truncation_of_a_payload_is_refused():
    census = collections.Counter()
    _payload_faults(census)
    flips_in_meta = {how for (kind, region, how) in census
                     if kind == "payload: bit flip" and region == "header: trpl_ros metadata string"}
    # a flip that leaves the header and the metadata JSON valid (a digit, a letter in a string)
    # is caught by the metadata digest; one that breaks either JSON by the parsers
    assert "metadata digest" in flips_in_meta and flips_in_meta <= {
        "metadata digest", "safetensors parser", "metadata JSON", "digest entries", "metadata key"}


def test_foreign_files_and_payloads_are_refused_naming_the_path(tmp_path):
    census = collections.Counter()
    assert sum(census.values()) == 0 and _foreign_faults(tmp_path, census) == sum(census.values()) >= 27


def test_corrupt_payload_through_load_skill_is_refused():
    payload, _ = _skill_payload()
    flipped = _flip(payload, len(payload) - 3, 5)  # inside the policy weights
    with pytest.raises(CheckpointError, match=r"^payload: corrupt file \(tensor data does not match"):
        load_skill(flipped)


# ---- kill during save ---------------------------------------------------------------------------

_WRITER = r"""
import sys, torch
from trpl_ros.learning.checkpoint import save_checkpoint
torch.set_num_threads(1)
path, start, numel = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
for i in range(start, start + 10_000):
    save_checkpoint(path, {"big": torch.full((numel,), float(i)), "version": torch.tensor(i)}, {"iteration": i})
    print(i, flush=True)
"""


def _kill_trial(latest: Path, start: int, numel: int, rng: random.Random, wait_for_temp: bool) -> tuple[int, bool]:
    """Run the writer from version ``start`` and SIGKILL it; the last version it reported complete
    and whether the kill left a temp file (it struck inside a save)."""
    child = subprocess.Popen([sys.executable, "-c", _WRITER, str(latest), str(start), str(numel)],
                             stdout=subprocess.PIPE, text=True, cwd=REPO_ROOT)
    reported = []
    reader = threading.Thread(target=lambda: reported.extend(int(line) for line in child.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 120
    while not reported and time.monotonic() < deadline and child.poll() is None:
        time.sleep(0.005)
    assert reported, "the writer never completed a save"
    if wait_for_temp:  # kill part-way into a save: 0-20 ms after its temp file appears
        while not list(latest.parent.glob(f".{latest.name}.*.tmp")) and time.monotonic() < deadline:
            time.sleep(0.001)
        time.sleep(rng.uniform(0, 0.02))
    else:  # at a random moment
        time.sleep(rng.uniform(0, 1.0))
    child.kill()
    child.wait()
    reader.join(10)
    return reported[-1], any(p.name.startswith(".") for p in latest.parent.iterdir())


def test_a_process_killed_during_save_leaves_a_complete_latest(tmp_path):
    latest = tmp_path / "checkpoints" / "latest.safetensors"
    numel = 8_000_000  # 32 MB per save: a save takes long enough to be killed inside
    save_checkpoint(latest, {"big": torch.full((numel,), 0.0), "version": torch.tensor(0)}, {"iteration": 0})
    rng = random.Random(20)
    version, kills_mid_save = 0, 0
    for trial in range(8):
        last_reported, temp_at_kill = _kill_trial(latest, version + 1, numel, rng, wait_for_temp=trial % 4 != 3)
        kills_mid_save += temp_at_kill
        tensors, meta = load_checkpoint(latest)  # complete and passing the digest
        version = meta["iteration"]
        assert version in (last_reported, last_reported + 1), (version, last_reported)
        assert int(tensors["version"]) == version and bool(torch.all(tensors["big"] == float(version)))
        # leftovers: save_checkpoint's ".latest.safetensors.*.tmp" and the ".tmp*" file
        # safetensors itself writes through; hidden, never "*.safetensors", refused if partial
        leftovers = [p for p in latest.parent.iterdir() if p != latest]
        assert sorted(latest.parent.glob("*.safetensors")) == [latest]
        assert all(p.name.startswith(".") and ".tmp" in p.name for p in leftovers), leftovers
        for temp in leftovers:
            try:
                load_checkpoint(temp)
            except CheckpointError as err:
                assert str(temp) in str(err)
            temp.unlink()
    assert kills_mid_save >= 4, kills_mid_save  # most kills struck inside a save


# ---- CLI surfaces -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def step_checkpoint(tmp_path_factory):
    from trpl_ros.learning.config import load_config
    from trpl_ros.learning.trainers.onpolicy import Trainer

    tiny = ["env.id=trpl_ros/PointMass-v0", "env.num_envs=2", "policy.hidden=[8]", "value.hidden=[8]",
            "trainer.eval_episodes=1", "trainer.tensorboard=false", "trainer.progress_bar=false"]
    out = tmp_path_factory.mktemp("run")
    trainer = Trainer(load_config(None, [*tiny, f"trainer.out_dir={out}"]), default_callbacks=False)
    path = trainer.save(out / "latest.safetensors")
    trainer.close()
    return path


def _corruptions(good: Path, tmp: Path) -> dict[str, Path]:
    data = good.read_bytes()
    regions = _regions(data)
    cases = {"flip in tensor data": _flip(data, regions["tensor data"][len(regions["tensor data"]) // 2], 3),
             "flip in a metadata digit": None, "truncated": data[: len(data) // 2], "empty": b"",
             "random bytes": random.Random(3).randbytes(256)}
    meta_span = regions["header: trpl_ros metadata string"]
    digit = next(o for o in meta_span if data[o:o + 1] in b"0123456789"[:8])  # 0-7: bit 0 keeps it a digit
    cases["flip in a metadata digit"] = _flip(data, digit, 0)
    paths = {}
    for name, content in cases.items():
        paths[name] = tmp / f"corrupt {name}.safetensors"
        paths[name].write_bytes(content)
    return paths


def test_evaluate_cli_refuses_a_corrupt_checkpoint_in_one_line(step_checkpoint, tmp_path, capsys):
    from trpl_ros.cli import evaluate

    assert evaluate.main(["--checkpoint", str(step_checkpoint), "--episodes", "1"]) == 0
    capsys.readouterr()
    for name, path in _corruptions(step_checkpoint, tmp_path).items():
        assert evaluate.main(["--checkpoint", str(path)]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(path) in err and err.startswith("evaluate: error: checkpoint "), err
    # and as a process: exit code 2, one stderr line naming the file, no traceback
    corrupt = _corruptions(step_checkpoint, tmp_path)["flip in tensor data"]
    proc = subprocess.run([sys.executable, "-m", "trpl_ros.cli.evaluate", "--checkpoint", str(corrupt)],
                          capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and str(corrupt) in proc.stderr and "Traceback" not in proc.stderr
    assert "corrupt file (tensor data does not match its SHA-256 digest)" in proc.stderr
    assert "re-train, or load another checkpoint" in proc.stderr


def test_train_cli_resume_refuses_a_corrupt_checkpoint_in_one_line(step_checkpoint, tmp_path, capsys):
    from trpl_ros.cli import train

    for name, path in _corruptions(step_checkpoint, tmp_path).items():
        assert train.main(["--resume", str(path)]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(path) in err and err.startswith("train: error: checkpoint "), err


# ---- census as a script -------------------------------------------------------------------------

def census() -> collections.Counter:
    import tempfile

    counts = collections.Counter()
    with tempfile.TemporaryDirectory() as tmp:
        _file_faults(Path(tmp), counts)
        _payload_faults(counts)
        _foreign_faults(Path(tmp), counts)
    return counts


if __name__ == "__main__":
    counts = census()
    by_kind = collections.defaultdict(collections.Counter)
    for (kind, region, how), count in counts.items():
        by_kind[kind, region][how] += count
    print(f"{'kind':<22} {'where':<40} {'tried':>6} {'refused':>7}  caught by")
    for (kind, region), hows in sorted(by_kind.items()):
        n = sum(hows.values())
        print(f"{kind:<22} {region:<40} {n:>6} {n:>7}  " + ", ".join(f"{h} {c}" for h, c in hows.most_common()))
    print(f"total: {sum(counts.values())} tried, {sum(counts.values())} refused with a one-line CheckpointError")
