"""The README's Python example runs as written (the sweep swapped for a two-run one)."""

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

TINY_SWEEP = """\
name = "tiny"
[base]
plant = "ideal"
duration_s = 2.0
step_s = 0.1
output.report = false
[grid]
"platoon.size" = [3, 4]
"""


def _example() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    block = text[text.index("The same from Python"):]
    return re.search(r"```python\n(.*?)```", block, re.S).group(1)


def test_the_python_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sumo_scenarios").symlink_to(REPO / "sumo_scenarios")
    (tmp_path / "tiny.toml").write_text(TINY_SWEEP)
    code = _example()
    assert "platoon.run_sweep(" in code
    code = code.replace("sumo_scenarios/sweeps/saturated-scale-ideal.toml", "tiny.toml")
    ns: dict = {}
    values = []
    for node in ast.parse(code).body:
        if isinstance(node, ast.Expr):
            values.append(eval(compile(ast.Expression(node.value), "<readme>", "eval"), ns))
        else:
            exec(compile(ast.Module([node], []), "<readme>", "exec"), ns)
    import platoon

    m = ns["m"]
    assert isinstance(m, platoon.Metrics)
    assert platoon.load_metrics("runs/demo") == m
    assert (tmp_path / "runs" / "cmp" / "report.html").is_file()
    results = values[-1]
    assert sorted(results["status"]) == ["ok", "ok"]
    assert "metrics.string_stability.max_peak_abs_error_m" in results.columns


@pytest.mark.parametrize("name", ["run_experiment", "run_comparison", "run_sweep", "load_run",
                                  "load_metrics", "load_results"])
def test_the_example_names_the_public_api(name):
    assert f"platoon.{name}(" in _example()
