"""``teleadapt reproduce`` on a shortened horizon (issue 6).

One library run (module fixture, two worker processes) writes every file; the tests read
them: every figure in PNG and SVG with the expected axes (counted in the SVG) and lines
(counted on the figures redrawn from the saved traces), the tables, a page with no
reference outside itself. The CLI then runs again into the same folder with ``--json``
which must replace the folder whole; a folder that is not
ours is refused; a failing run leaves the old output as it was; ``--redraw`` rebuilds the
figures from the traces.
"""

import csv
import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from teleadapt import reproduce as rp
from teleadapt.cli import app
from teleadapt.plots import fig8_panels, fig9_subset
from teleadapt.trace import load_trace

#: long enough to reach contact with each object (at about 5 s), short enough to be quick
DURATION = 6.5
POINTS = 1000
runner = CliRunner()

PANEL_AXES = {"a": 3, "b": 1, "c": 3, "d": 1, "e": 3}


def expected_figure_stems() -> list[str]:
    stems = [s for s, _ in rp._FIG4]
    for c in rp.CASES:
        stems += [c.figure.format(panel=p) for p in "abcde"] if c.layout == "fig8" else [c.figure]
    return stems


def expected_files() -> set[str]:
    files = {f"figures/{s}.{ext}" for s in expected_figure_stems() for ext in ("png", "svg")}
    files |= {f"traces/{c.key}.npz" for c in rp.CASES} | {f"scenarios/{c.key}.toml" for c in rp.CASES}
    files |= {"traces/workspace.npz", "workspace.json", "metrics.csv", "metrics.md", "claims.md", "metrics.json",
              "report.html", "manifest.json"}
    return files


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "out"
    events = []
    result = rp.reproduce(out, duration=DURATION, points=POINTS, jobs=2, on_event=events.append)
    return out, result, events


# ------------------------------------------------------------------------------ files


def test_every_file_is_written_and_nothing_else(run):
    out, result, _ = run
    assert tree(out) == expected_files()
    assert set(result.files) == expected_files()
    assert [p.name for p in out.parent.iterdir()] == ["out"]  # no staging folder left beside it
    assert rp.is_reproduce_output(out)
    mask = os.umask(0)
    os.umask(mask)
    for p in out.rglob("*"):  # as the umask allows, not the 0600 of temporary files
        assert p.stat().st_mode & 0o777 == (0o777 if p.is_dir() else 0o666) & ~mask, p


def test_pngs_and_svgs_are_whole(run):
    out, _, _ = run
    for stem in expected_figure_stems():
        png = (out / "figures" / f"{stem}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, stem
        svg = (out / "figures" / f"{stem}.svg").read_text()
        assert svg.lstrip().startswith("<?xml") and svg.rstrip().endswith("</svg>"), stem


def test_svg_axes_counts(run):
    out, _, _ = run
    for c in rp.CASES:
        if c.layout == "fig8":
            for p, n in PANEL_AXES.items():
                svg = (out / "figures" / f"{c.figure.format(panel=p)}.svg").read_text()
                assert svg.count('<g id="axes_') == n, (c.key, p)
        else:
            assert (out / "figures" / f"{c.figure}.svg").read_text().count('<g id="axes_') == 9, c.key
    for stem, _ in rp._FIG4:
        assert (out / "figures" / f"{stem}.svg").read_text().count('<g id="axes_') == 3


def _lines(ax) -> int:
    return len(ax.get_lines())


def _check_labels(fig):
    """Every axes has a y label with a unit; the bottom row says time in seconds; a legend exists."""
    for ax in fig.axes:
        assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), ax.get_ylabel()
    assert any(ax.get_xlabel() == "time [s]" for ax in fig.axes)
    assert fig.legends or any(ax.get_legend() is not None for ax in fig.axes)
    assert fig._suptitle is not None or any(ax.get_title() for ax in fig.axes)


def test_fig8_axes_and_lines_from_the_saved_trace(run):
    out, _, _ = run
    tr = load_trace(out / "traces" / "object1.npz")
    panels = fig8_panels(tr)
    assert {k: len(f.axes) for k, f in panels.items()} == PANEL_AXES
    # (a): x carries leader, follower, modified trajectory and the surface; y, z leader and follower
    assert [_lines(ax) for ax in panels["a"].axes] == [4, 2, 2]
    assert _lines(panels["b"].axes[0]) == 3  # operator, environment, target force
    assert [_lines(ax) for ax in panels["c"].axes] == [2, 2, 2]  # error and zero line
    assert _lines(panels["d"].axes[0]) == 2
    assert [_lines(ax) for ax in panels["e"].axes] == [3, 3, 2]  # (handed,) estimate, real
    for f in panels.values():
        _check_labels(f)
    labels = [ln.get_label() for ln in panels["a"].axes[0].get_lines()]
    assert labels[:2] == ["leader (mapped by eq. 9)", "follower"] and "object 1 surface" in labels


def test_fig8_other_objects_push_their_own_axis(run):
    out, _, _ = run
    for key, axis in (("object2", 1), ("object3", 2)):
        a = fig8_panels(load_trace(out / "traces" / f"{key}.npz"))["a"]
        n = [_lines(ax) for ax in a.axes]
        assert n[axis] == 4 and sum(n) == 8, (key, n)


def test_fig9_axes_and_lines(run):
    out, _, _ = run
    ideal = load_trace(out / "traces" / "object1.npz")
    f = fig9_subset(load_trace(out / "traces" / "perturbed-follower.npz"), ideal, title="C")
    assert len(f.axes) == 9
    # tracking x: ideal follower, leader, follower, modified, surface; y, z: ideal, leader, follower
    # errors: ideal, this run, zero; force: ideal F_e, F_h, F_e; force error: ideal, this, zero; shift: ideal, this
    assert [_lines(ax) for ax in f.axes] == [5, 3, 3, 3, 3, 3, 3, 3, 2]
    _check_labels(f)
    assert len(f.legends) == 1
    alone = fig9_subset(load_trace(out / "traces" / "perturbed-follower.npz"), None)
    assert [_lines(ax) for ax in alone.axes] == [4, 2, 2, 2, 2, 2, 2, 2, 1]


# ------------------------------------------------------------------------------ tables, claims, page


def test_metrics_tables_one_row_per_case(run):
    out, result, _ = run
    table = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["case"] for r in table] == [c.key for c in rp.CASES]
    assert [r["preset"] for r in table] == [c.preset for c in rp.CASES]
    assert all(r["finite"] == "True" for r in table)
    md = (out / "metrics.md").read_text().strip().splitlines()
    assert sum(line.startswith("| ") and not line.startswith("| case") for line in md) == len(rp.CASES)
    assert result.ok and set(result.metrics) == {c.key for c in rp.CASES}


def test_claims_in_the_table_the_page_and_the_summary(run):
    out, result, _ = run
    md = (out / "claims.md").read_text()
    page = (out / "report.html").read_text()
    assert len(result.claims) == 13
    for c in result.claims:
        assert c.title in md and c.source in md
    # the workspace claims are measured (and fail as measured, docs/workspace.md)
    ws = {c.key: c for c in result.claims}
    assert ws["workspace-ratio"].holds is False and ws["workspace-overlap"].holds is False
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["claims_total"] == 13 and len(summary["cases"]) == len(rp.CASES)
    assert "<h2 id='claims'>" in page


def test_report_is_self_contained(run):
    from test_report import external_references

    out, _, _ = run
    page = (out / "report.html").read_text()
    assert external_references(page) == []
    assert page.count("data:image/png;base64,") == len(expected_figure_stems())
    for c in rp.CASES:  # the scenario of each run
        assert f"<code>{c.key}</code>" in page
    assert "numba" in page and "matplotlib" in page  # software versions


def test_scenarios_rerun_as_written(run):
    from teleadapt.scenario import load_scenario

    out, _, _ = run
    sc = load_scenario(out / "scenarios" / "perturbed-both.toml")
    assert sc.name == "paper-perturbed-both" and sc.duration == DURATION and sc.extends is None
    assert sc.follower.perturbation.payload_kg == 5.0
    tr = load_trace(out / "traces" / "perturbed-both.npz")
    assert tr.scenario["follower"]["perturbation"]["payload_kg"] == 5.0


def test_progress_events(run):
    _, _, events = run
    for c in rp.CASES:
        kinds = [e.kind for e in events if e.task == c.key]
        assert kinds[0] == "begin" and kinds[-1] == "end" and "advance" in kinds, (c.key, kinds)
        ticks = [e.done for e in events if e.task == c.key and e.kind == "advance"]
        assert ticks == sorted(ticks) and ticks[-1] == round(DURATION / 1e-3)
    assert [e.kind for e in events if e.task == "compile"] == ["begin", "end"]
    assert any(e.task == "workspace" and e.kind == "end" for e in events)


# ------------------------------------------------------------------------------ CLI, swap, refusal


def test_cli_json_replaces_the_folder_whole(run):
    out, _, _ = run
    (out / "stale-file.txt").write_text("from an older run")
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--duration", str(DURATION), "--points",
                              str(POINTS), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert set(summary["files"]) == expected_files()
    assert {c["key"] for c in summary["claims"]} >= {"free-space", "fig9a-close", "workspace-ratio"}
    assert summary["cases"]["object1"]["metrics"]["ticks"] == round(DURATION / 1e-3)
    assert tree(out) == expected_files()  # the stale file went with the old folder
    assert [p.name for p in out.parent.iterdir()] == ["out"]


def test_cli_refuses_a_folder_that_is_not_ours(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--quiet"])
    assert res.exit_code == 2
    assert "--force" in res.output
    assert tree(out) == {"thesis.tex"} and sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_a_failing_run_leaves_the_old_output(tmp_path, run):
    out = tmp_path / "out"
    out.mkdir()
    (out / rp.MANIFEST).write_text(json.dumps({"format": rp.FORMAT}))
    (out / "old.txt").write_text("old")
    bad = (rp.Case("bad", "no-such-preset", "ideal", "bad", "fig8", "fig8{panel}_bad", "x"),)
    with pytest.raises(rp.ReproduceError, match="no-such-preset"):
        rp.reproduce(out, cases=bad, jobs=1)
    assert tree(out) == {rp.MANIFEST, "old.txt"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_force_replaces_a_foreign_folder(tmp_path, monkeypatch):
    out = tmp_path / "x"
    out.mkdir()
    (out / "a.txt").write_text("a")
    with pytest.raises(rp.OutputExists):
        rp._check_out(out, force=False)
    rp._check_out(out, force=True)
    (tmp_path / "empty").mkdir()
    rp._check_out(tmp_path / "empty", force=False)  # an empty folder holds nothing to lose
    (tmp_path / "file").write_text("")
    with pytest.raises(rp.OutputExists):
        rp._check_out(tmp_path / "file", force=True)


@pytest.mark.parametrize("exchange", [True, False])
def test_swap_into_place(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(rp, "_exchange", lambda a, b: False)
    out, new = tmp_path / "out", tmp_path / ".out.new"
    out.mkdir()
    (out / "old").write_text("old")
    new.mkdir()
    (new / "new").write_text("new")
    rp._swap_into_place(new, out)
    assert tree(out) == {"new"} and sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    fresh = tmp_path / ".fresh"
    fresh.mkdir()
    rp._swap_into_place(fresh, tmp_path / "absent")
    assert (tmp_path / "absent").is_dir() and not fresh.exists()


def test_redraw_from_the_traces(run):
    out, _, _ = run
    trace_bytes = (out / "traces" / "perturbed-leader.npz").read_bytes()
    (out / "figures" / "fig9B_leader_only.png").unlink()
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--redraw", "--quiet"])
    assert res.exit_code == 0, res.output
    assert tree(out) == expected_files()
    assert (out / "traces" / "perturbed-leader.npz").read_bytes() == trace_bytes
    assert json.loads((out / rp.MANIFEST).read_text())["redraw"] is True


def test_in_process_with_one_job_and_a_shorter_case_list(tmp_path):
    """``jobs=1`` runs everything here; a case list without fig. 9's subsets leaves those claims unmeasured."""
    cases = (rp.CASES[0], rp.CASES[3])
    events = []
    result = rp.reproduce(tmp_path / "o", cases=cases, jobs=1, duration=1.0, points=200, on_event=events.append)
    assert set(result.metrics) == {"object1", "perturbed-both"}
    assert (tmp_path / "o" / "figures" / "fig9A_both.svg").is_file()
    assert [e.done for e in events if e.task == "object1" and e.kind == "advance"][-1] == 1000
    by = {c.key: c.holds for c in result.claims}
    assert by["fig9b-force"] is None and by["none-worst"] is None


def test_redraw_needs_an_output(tmp_path):
    res = runner.invoke(app, ["reproduce", "--out", str(tmp_path / "none"), "--redraw", "--quiet"])
    assert res.exit_code == 1 and "--redraw" in res.output


def test_one_place_for_the_cases():
    keys = [c.key for c in rp.CASES]
    assert len(set(keys)) == len(keys) == 7
    roles = rp._roles(rp.CASES)
    assert set(roles.ideal) == {"object1", "object2", "object3"} and roles.reference == "object1"
    assert (roles.both, roles.leader_only, roles.follower_only, roles.none) == (
        "perturbed-both", "perturbed-leader", "perturbed-follower", "perturbed-none")
    from teleadapt.scenario import list_presets

    assert {c.preset for c in rp.CASES} <= set(list_presets())
