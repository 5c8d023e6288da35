"""``teleadapt run|scenario|presets`` through typer's test runner (issue 4).

One short run of a preset writes everything (module fixture, shared); the error paths
check that an invalid scenario exits with code 2, names the key and writes nothing.
"""

import json
import math
import tomllib

import numpy as np
import pytest
from typer.testing import CliRunner

from teleadapt.cli import app
from teleadapt.metrics import compute_metrics
from teleadapt.scenario import list_presets, load_scenario, scenario_from_dict
from teleadapt.trace import load_trace

#: long enough to include the first contact with object 1 (at about 5 s), short enough to be quick
DURATION = 6.0
PANELS = "abcde"

runner = CliRunner()


def _flat(text: str) -> str:
    """Output with whitespace runs collapsed: rich wraps long lines at the terminal width."""
    return " ".join(text.split())


def _metric_eq(a, b) -> bool:
    """JSON writes NaN as null."""
    nan_a = a is None or (isinstance(a, float) and math.isnan(a))
    nan_b = b is None or (isinstance(b, float) and math.isnan(b))
    if nan_a or nan_b:
        return nan_a and nan_b
    return a == b


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "obj1"
    res = runner.invoke(app, ["run", "paper-ideal-object1", "--out", str(out), "--set", f"duration={DURATION}",
                              "--quiet"])
    assert res.exit_code == 0, res.output
    return out


# ------------------------------------------------------------------------------ run


def test_run_writes_every_artefact(run_dir):
    names = {p.name for p in run_dir.iterdir()}
    expected = {"trace.npz", "metrics.json", "scenario.toml"}
    expected |= {f"fig8{k}.{ext}" for k in PANELS for ext in ("png", "svg")}
    assert names == expected  # and no temporary files left behind
    for k in PANELS:
        png = (run_dir / f"fig8{k}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
        svg = (run_dir / f"fig8{k}.svg").read_text()
        assert "<svg" in svg and svg.rstrip().endswith("</svg>")


def test_run_trace_is_the_overridden_scenario(run_dir):
    tr = load_trace(run_dir / "trace.npz")
    sc = load_scenario("paper-ideal-object1").override({"duration": DURATION})
    assert tr.scenario == sc.to_dict()
    assert tr.meta["ticks"] == len(tr) == round(DURATION / sc.dt)
    assert tr.t[-1] == pytest.approx(DURATION - sc.dt)
    assert np.any(tr["sel"][:, 0] > 0)  # the run reached the object


def test_run_metrics_json_has_the_keys_and_values_of_compute_metrics(run_dir):
    m = json.loads((run_dir / "metrics.json").read_text())
    ref = compute_metrics(load_trace(run_dir / "trace.npz"))
    assert list(m) == list(ref)
    for key in ("position_error_free_rms_m", "position_error_max_m", "leader_follower_shift_contact_m",
                "force_error_steady_rel", "stiffness_converge_s", "damping_converge_s", "handed_K_max_rel_error",
                "finite"):
        assert key in m
    for k in ref:
        assert _metric_eq(m[k], ref[k]), k
    assert m["finite"] is True and m["ticks"] == round(DURATION / 1e-3)


def test_run_scenario_toml_loads_back_equal(run_dir):
    sc = load_scenario(run_dir / "scenario.toml")
    assert sc == load_scenario("paper-ideal-object1").override({"duration": DURATION})
    assert scenario_from_dict(tomllib.loads((run_dir / "scenario.toml").read_text())) == sc


def test_run_no_svg_and_json(tmp_path):
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", "paper-ideal-object2", "--out", str(out), "--set", "duration=1.0",
                              "--set", "seed=2", "--no-svg", "--json"])
    assert res.exit_code == 0, res.output
    m = json.loads(res.output)  # stdout is the metrics and nothing else
    assert m["ticks"] == 1000 and m["finite"] is True
    names = {p.name for p in out.iterdir()}
    assert names == {"trace.npz", "metrics.json", "scenario.toml"} | {f"fig8{k}.png" for k in PANELS}
    sc = load_scenario(out / "scenario.toml")
    assert sc.seed == 2 and sc.name == "paper-ideal-object2"


def test_run_table_lists_metrics_and_files(tmp_path):
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", "paper-ideal-object1", "--out", str(out), "--set", "duration=0.5",
                              "--no-svg"])
    assert res.exit_code == 0, res.output
    text = _flat(res.output)
    assert "position_error_free_rms_m" in text and "finite" in text
    packed = "".join(res.output.split())  # rich may break a long path inside a file name ("trace. npz")
    assert "trace.npz" in packed and "metrics.json" in packed


def test_run_a_user_file(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('extends = "paper-ideal-object1"\nname = "mine"\nduration = 0.5\n\n[follower.gains]\nkp = 600.0\n')
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", str(p), "--out", str(out), "-q", "--no-svg"])
    assert res.exit_code == 0, res.output
    assert load_scenario(out / "scenario.toml").follower.gains.kp == 600.0


def test_unstable_gain_is_refused_up_front(tmp_path):
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", "paper-ideal-object1", "--out", str(out), "--set", "duration=0.5",
                              "--set", "follower.gains.kp=1e9", "-q", "--no-svg"])
    assert res.exit_code == 2 and "follower.gains.kp" in _flat(res.output) and not out.exists()


def test_run_that_diverges_exits_1(tmp_path):
    # each value within its range, together unstable: a stiff, heavily damped hand on the Omni
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", "paper-ideal-object1", "--out", str(out), "--set", "duration=0.5",
                              "--set", "operator.kh=1e5", "--set", "operator.bh=100", "-q", "--no-svg"])
    assert res.exit_code == 1
    assert "non-finite" in _flat(res.output)
    assert json.loads((out / "metrics.json").read_text())["finite"] is False


# ------------------------------------------------------------------------------ validation through the CLI


BAD_FILES = {
    "unknown key": ('extends = "paper-ideal-object1"\n[estimator]\nforgeting = 0.95\n', ["estimator.forgeting"]),
    "wrong type": ('extends = "paper-ideal-object1"\nduration = "long"\n', ["duration"]),
    "forgetting above 1": ('extends = "paper-ideal-object1"\n[estimator]\nforgetting = 1.5\n',
                           ["estimator.forgetting", "(0, 1]"]),
    "forgetting 0": ('extends = "paper-ideal-object1"\n[estimator]\nforgetting = 0.0\n',
                     ["estimator.forgetting", "(0, 1]"]),
    "negative stiffness": ('extends = "paper-ideal-object1"\n[[objects]]\naxis = "x"\nnormal = 1\nrest = 0.6\n'
                           "stiffness = -500.0\n", ["objects.0.stiffness", "[0, 1e+07]"]),
    "waypoint outside": ('extends = "paper-ideal-object1"\n[[operator.actions]]\nkind = "move"\nt0 = 0.5\n'
                         "t1 = 1.0\ntarget = [5.0, 5.0, 5.0]\n", ["operator.actions.0.target", "outside"]),
    "bad TOML": ("duration = = 1\n", ["not valid TOML"]),
    "unknown preset": ('extends = "nope"\n', ["extends", "nope"]),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_run_invalid_file_exits_2_naming_the_key(tmp_path, case):
    text, needles = BAD_FILES[case]
    p = tmp_path / "bad.toml"
    p.write_text(text)
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", str(p), "--out", str(out)])
    assert res.exit_code == 2, res.output
    flat = _flat(res.output)
    assert "error" in flat
    for needle in needles:
        assert needle in flat, flat
    assert not out.exists()  # rejected before anything ran or was written


@pytest.mark.parametrize("sets, needles", [
    (["estimator.forgetting=1.5"], ["estimator.forgetting", "(0, 1]"]),
    (["follower.gains.kpp=600"], ["follower.gains.kpp", "unknown key"]),
    (["duration=-1"], ["duration", "(0, 1e+06]"]),
])
def test_run_invalid_set_exits_2_naming_the_key(tmp_path, sets, needles):
    out = tmp_path / "o"
    args = ["run", "paper-ideal-object1", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    flat = _flat(res.output)
    for needle in needles:
        assert needle in flat, flat
    assert not out.exists()


def test_run_invalid_lateral_extent_exits_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('extends = "paper-ideal-object1"\n[[objects]]\naxis = "x"\nnormal = 1\nrest = 0.6\n'
                 'stiffness = 500.0\nlateral = { x = [0.0, 1.0] }\n')
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", str(p), "--out", str(out)])
    assert res.exit_code == 2 and "objects.0.lateral" in _flat(res.output)
    assert not out.exists()


def test_set_without_equals_is_a_usage_error(tmp_path):
    res = runner.invoke(app, ["run", "paper-ideal-object1", "--out", str(tmp_path / "o"), "--set", "duration"])
    assert res.exit_code == 2
    assert "KEY=VALUE" in _flat(res.output)


def test_scenario_command_rejects_an_invalid_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('extends = "paper-ideal-object1"\n[estimator]\nforgetting = 1.5\n')
    res = runner.invoke(app, ["scenario", str(p)])
    assert res.exit_code == 2 and "estimator.forgetting" in _flat(res.output)


# ------------------------------------------------------------------------------ presets, scenario


def test_presets_command_lists_every_preset():
    res = runner.invoke(app, ["presets"])
    assert res.exit_code == 0
    flat = _flat(res.output)
    for name in list_presets():
        assert name in flat


@pytest.mark.parametrize("name", ["paper-ideal-object1", "paper-ideal-object3"])
def test_scenario_command_prints_the_resolved_toml(name):
    res = runner.invoke(app, ["scenario", name, "--set", "follower.gains.kp=600"])
    assert res.exit_code == 0, res.output
    sc = scenario_from_dict(tomllib.loads(res.output))
    assert sc == load_scenario(name).override({"follower.gains.kp": 600})


def test_set_values_are_parsed_as_toml():
    res = runner.invoke(app, ["scenario", "paper-ideal-object1", "--set", "mapping.scale=[2.9, 3.0, 4.4]",
                              "--set", "name=bare-string", "--set", 'description="quoted"'])
    assert res.exit_code == 0, res.output
    sc = scenario_from_dict(tomllib.loads(res.output))
    assert sc.mapping.scale == [2.9, 3.0, 4.4] and sc.name == "bare-string" and sc.description == "quoted"
