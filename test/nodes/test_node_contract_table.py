"""The README's topic table is rendered from msg_schemas: one row per endpoint, the schema's values."""

from trpl_ros.nodes.contract import load_contract
from trpl_ros.nodes.contract_table import main, render_table


def test_table_has_one_row_per_endpoint_with_the_schema_values(capsys):
    contract = load_contract()
    lines = render_table().splitlines()
    rows = {line.split(" | ")[0][3:-1]: line for line in lines[2:]}
    assert len(lines) == 2 + len(contract) and set(rows) == set(contract)
    policy = rows["learner/policy"]
    assert "`std_msgs/msg/UInt8MultiArray`" in policy and "reliable, transient_local, keep_last 1" in policy
    assert all(line.count(" | ") == 7 for line in lines[2:])  # 8 cells: no unescaped '|' in a summary
    assert main([]) == 0 and capsys.readouterr().out == render_table()


def test_a_schema_folder_without_schemas_is_one_error_line(tmp_path, capsys):
    assert main(["--schema-dir", str(tmp_path)]) == 2
    assert "no *.yaml schemas" in capsys.readouterr().err
