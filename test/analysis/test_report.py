"""The accuracy report (rocket_ads.analysis.report): README block, CLI errors, the quick form."""

from __future__ import annotations

import importlib.util
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from rocket_ads.analysis import report
from rocket_ads.analysis.figures import FIGURES
from rocket_ads.analysis.report import final_step_sentence
from rocket_ads.cli import main

REPO = Path(__file__).resolve().parents[2]
HAVE_DASK = importlib.util.find_spec("dask") is not None


def _readme_copy(tmp_path: Path) -> Path:
    p = tmp_path / "README.md"
    shutil.copy(REPO / "README.md", p)
    return p


def _split(text: str) -> tuple[str, str, str]:
    i = text.index(report.MARK_START) + len(report.MARK_START)
    j = text.index(report.MARK_END)
    return text[:i], text[i:j], text[j:]


def test_update_readme_replaces_only_the_marked_block(tmp_path: Path) -> None:
    p = _readme_copy(tmp_path)
    before = p.read_text()
    head, _, tail = _split(before)
    table = (
        "| case | quantity | paper | this project | |\n"
        "| --- | --- | --- | --- | --- |\n| a | b | c | d | |"
    )
    report.update_readme(p, table)
    after = p.read_text()
    h2, block, t2 = _split(after)
    assert h2 == head and t2 == tail
    assert block.strip() == table
    report.update_readme(p, table)  # idempotent
    assert p.read_text() == after


def test_update_readme_without_markers_is_an_error(tmp_path: Path) -> None:
    p = tmp_path / "README.md"
    p.write_text("# a readme\n\nno markers here\n")
    with pytest.raises(report.ReportError, match="report-table:start"):
        report.update_readme(p, "| x |")
    assert p.read_text() == "# a readme\n\nno markers here\n"
    with pytest.raises(report.ReportError, match="not found"):
        report.update_readme(tmp_path / "missing.md", "| x |")


@pytest.mark.skipif(HAVE_DASK, reason="dask is installed here")
def test_report_with_scheduler_but_no_dask_fails_clearly(tmp_path: Path, capsys) -> None:
    rc = main(
        ["report", "--out", str(tmp_path / "r"), "--quick", "--scheduler", "tcp://127.0.0.1:9"]
    )
    assert rc == 1
    err = capsys.readouterr().err
    assert "dask" in err and "not installed" in err
    assert not (tmp_path / "r" / "REPORT.md").exists()


def test_final_step_sentence_splits_the_excess() -> None:
    fs = {"nees_filter": 40.0, "nees_truth_linearised": 33.5, "bounds": [26.1, 32.1],
          "n_dof": 29, "n_runs": 25}  # fmt: skip
    text = final_step_sentence(fs)
    assert "40.0 with its own covariance and 33.5 with" in text
    assert "of the excess 11.0 over 29, 6.5 is the covariance and 4.5 the estimate" in text
    for y in (32.9, 38.0):  # the covariance is (about) the exact-Jacobian one
        est = final_step_sentence({**fs, "nees_filter": 33.1 if y < 33 else 37.4,
                                   "nees_truth_linearised": y})  # fmt: skip
        assert "is in the estimate" in est and "is the covariance" not in est
    inside = final_step_sentence({**fs, "nees_filter": 29.5, "nees_truth_linearised": 30.0})
    assert inside.endswith(": both inside.")
    low = final_step_sentence({**fs, "nees_filter": 20.0, "nees_truth_linearised": 21.0})
    assert "excess" not in low and "inside" not in low
    assert final_step_sentence(None) == ""


def test_more_flights_section_names_the_flights_above_their_target() -> None:
    def fl(name: str, seed: int, f: float, s: float, b: tuple[float, float] | None) -> dict:
        out = {"scenario": name, "seed": seed, "n_sun": 100 + seed,
               "filter_mean_deg": f, "smoother_mean_deg": s}  # fmt: skip
        if b is not None:
            out.update(bound_deg=b[0], bound_field_bias_deg=b[1])
        return out

    more = [fl("rich", 4, 0.9, 0.5, (0.5, 0.52)), fl("rich", 5, 1.0, 0.786, (0.694, 0.703)),
            fl("rich", 6, 0.4, 0.45, (0.3, 0.34)),
            fl("caper", 4, 0.4, 0.30, None), fl("caper", 5, 0.5, 0.31, None)]  # fmt: skip
    lines = report.more_flights_section({"more_flights": more})
    text = "\n".join(lines)
    assert lines[0] == "## Accuracy on more flights" and lines[-1] == ""
    assert "seeds 4-6" in text and "prior sigma 50 nT" in text
    rich = next(x for x in lines if x.startswith("| rich |"))
    caper = next(x for x in lines if x.startswith("| caper |"))
    assert text.index("| rich |") < text.index("| caper |")  # the standard order
    assert "| 3 | <= 0.7 |" in rich and "1 of 3: seed 5 0.786 (0.694 / 0.703)" in rich
    assert "0.786 (seed 5, 105 sun readings)" in rich
    # seed 6: the smoother above the filter; then the mean (range) of the two bounds
    assert rich.endswith("| 2 of 3 | 0.498 (0.300-0.694) | 0.521 (0.340-0.703) |")
    assert "| none |" in caper and caper.endswith("| every flight | n/a | n/a |")
    assert len(rich.split("|")) == len(lines[lines.index(rich) - 2].split("|"))  # the header
    assert report.more_flights_section({"more_flights": []}) == []
    assert report.more_flights_section({}) == []


def test_accuracy_flight_bounds_leave_the_solution_alone() -> None:
    """The bounds are computed from the filter run before the smoother takes its covariance
    over: with and without them the errors are identical; without them they are nan."""
    ov = {"duration_s": 120.0}
    on = report.accuracy_flight(report.EvalSpec("caper", 1, ov))
    off = report.accuracy_flight(report.EvalSpec("caper", 1, ov, bounds=False))
    for key in ("filter_mean_deg", "smoother_mean_deg", "n_sun"):
        assert on[key] == off[key], key
    assert np.isnan(off["bound_deg"]) and np.isnan(off["bound_field_bias_deg"])
    assert 0.0 < on["bound_deg"] < on["bound_field_bias_deg"] < 5.0


def test_bound_rms_deg_window_and_blocks() -> None:
    from rocket_ads.analysis.observability import LowerBound

    S = 6
    sm = np.zeros((S, 3, 3))
    sm[:, [0, 1, 2], [0, 1, 2]] = np.radians([1.0, 2.0, 2.0]) ** 2  # total 3 deg
    sm[0] *= 100.0  # outside the window below
    lb = LowerBound(sm, 4.0 * sm)
    rows = np.arange(1, S)  # step 0 is not a gyro step
    settled = np.ones(rows.size, bool)
    assert report.bound_rms_deg(lb, rows, settled) == pytest.approx(3.0)
    assert report.bound_rms_deg(lb, rows, settled, filtered=True) == pytest.approx(6.0)
    # an empty window falls back to every row
    rows0 = np.arange(S)
    w = np.zeros(S, bool)
    assert report.bound_rms_deg(lb, rows0, w) == pytest.approx(3.0 * np.sqrt((100 + 5) / 6))


def test_plan_from_args() -> None:
    import argparse

    q = report.ReportPlan.from_args(argparse.Namespace(quick=True, seeds=None, mc_runs=None))
    assert q.quick and q.seeds == (1,) and q.overrides["caper"]["duration_s"] == 300.0
    assert q.more_seeds == (2,) and report.ReportPlan.full().more_seeds == tuple(range(4, 14))
    f = report.ReportPlan.from_args(argparse.Namespace(quick=False, seeds=[4, 5], mc_runs=7))
    assert f.seeds == (4, 5) and f.mc_runs == 7 and not f.overrides
    with pytest.raises(report.ReportError):
        report.ReportPlan.from_args(argparse.Namespace(quick=False, seeds=None, mc_runs=1))


@pytest.mark.slow
def test_quick_report_end_to_end(tmp_path: Path, monkeypatch, capsys) -> None:
    """`rocket-ads report --quick --update-readme`: every row, every figure, README block."""
    readme = _readme_copy(tmp_path)
    head, _, tail = _split(readme.read_text())
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "rep"
    t0 = time.monotonic()
    rc = main(["report", "--out", str(out), "--quick", "--update-readme", "--workers", "2"])
    wall = time.monotonic() - t0
    assert rc == 0
    text = (out / "REPORT.md").read_text()
    data = json.loads((out / "report.json").read_text())
    # every row of the comparison table, for each scenario
    keys = {r["key"] for r in data["table"]}
    for k in ("rich_filter_mean", "rich_below1", "gramian", "imef_smoother", "imef_29_vs_6",
              "sun", "imef_nis", "imef_whiteness", "six_nis", "caper_smoother", "accuracy",
              "nees_rich", "nees_imef", "nees_caper", "bound", "time", "bounds"):  # fmt: skip
        assert k in keys, k
    # the products' bounds: the reference-field term only widens them
    for f in data["flights"]:
        for which in ("filter", "smoother"):
            own, fld = f[which]["inside_3sigma"], f[which]["inside_3sigma_field"]
            assert 0.0 < own <= fld <= 1.0, (f["scenario"], which, own, fld)
    for r in data["table"]:
        assert f"| {r['case']} | {r['quantity']} | {r['paper']} | {r['ours']} |" in text
    assert "Where we are worse than the paper, and why" in text
    assert "190" in text and "300 nT" in text  # the matched-model explanation
    # every figure file exists, is a PNG and is referenced
    stems = [s for s, _ in FIGURES.values()] + [f"nees_{n}" for n in ("rich", "imef", "caper")]
    for stem in stems:
        png = out / "figures" / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", stem
        assert f"figures/{stem}.png" in text
    # every scenario ran in this invocation
    assert {f["scenario"] for f in data["flights"]} == {"rich", "imef", "caper"}
    # the accuracy on a flight not in the repository (quick: one more seed per scenario)
    more = data["more_flights"]
    assert sorted(f["scenario"] for f in more) == ["caper", "imef", "rich"]
    assert all(f["seed"] == 2 and 0.0 < f["smoother_mean_deg"] < f["filter_mean_deg"] for f in more)
    # the bias-aware bound of each flight is above its 29-state bound, both in the section
    assert all(0.0 < f["bound_deg"] < f["bound_field_bias_deg"] for f in more)
    for f in more:
        assert f"{f['bound_deg']:.3f} | {f['bound_field_bias_deg']:.3f} |" in text
    assert "## Accuracy on more flights" in text
    for f in more:
        assert f"| {f['scenario']} | 1 | <= " in text
    assert set(data["monte_carlo"]) == {"rich", "imef", "caper"}
    assert all(d["n_runs"] == 4 for d in data["monte_carlo"].values())
    # the textbook form: the same matched model with the calibration drawn from the prior
    assert set(data["monte_carlo_prior"]) == {"rich", "imef", "caper"}
    assert all(d["n_runs"] == 4 for d in data["monte_carlo_prior"].values())
    assert "drawn from the filter's prior" in text
    z = np.abs(np.asarray(data["monte_carlo_prior"]["caper"]["fixed_calibration_z"]))
    assert z.size == 26  # the fixed calibration's place in the prior, computed in the run
    assert f"sum of squares {np.sum(z**2):.1f} against 26 expected" in text
    for name, d in data["monte_carlo_prior"].items():
        row = f"| {name} | 4 | {d['filter']['mean_of_mean_nees']:.1f}, "
        assert row in text, row
    # the last-step NEES with the filter's own and with the truth-linearised covariance
    for key in ("monte_carlo", "monte_carlo_prior"):
        for name, d in data[key].items():
            fs = d["final_step"]
            assert fs["n_runs"] == 4, (key, name)
            assert np.isfinite(fs["nees_filter"]) and np.isfinite(fs["nees_truth_linearised"])
            assert f"{fs['nees_filter']:.1f} / {fs['nees_truth_linearised']:.1f} |" in text
    # the 29-state filter beats the gyro-only baseline on every flight
    for f in data["flights"]:
        assert f["gyro_only"]["mean"] > 3 * f["filter"]["mean"]
    # README: only the marked block changed, and it holds the table of this run
    h2, block, t2 = _split(readme.read_text())
    assert h2 == head and t2 == tail
    assert "| case | quantity | paper | this project |" in block
    assert data["table"][0]["ours"] in block
    print(f"\nquick report: {wall:.0f} s wall")
    assert wall < 360.0  # the CI budget is ~3 min on 2 idle cores; leave room for load
