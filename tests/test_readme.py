"""The README stays a guide whose figures come from the results files: its table is what
scripts/readme_results.py writes, its two opening commands are the ones CI runs, and every link in the
documentation resolves."""

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RERUN = 'python -m pytest -q -m "not slow"'


def _script():
    spec = importlib.util.spec_from_file_location("readme_results", ROOT / "scripts" / "readme_results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _commands(text: str) -> list[str]:
    block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    return [line.split("  #")[0].strip() for line in block.splitlines() if line.strip()]


def test_readme_figures_are_what_the_script_generates():
    script = _script()
    text = README.read_text()
    blocks = script.render()
    assert set(blocks) == {"results", "limitations"}
    assert script.replace_between_markers(text, blocks) == text, \
        "README.md's results are stale: run python scripts/readme_results.py"


def _eval_metadata(folder: Path) -> dict:
    return json.loads((folder / "results_woi.json").read_text())["metadata"]


def test_the_woi_column_is_the_shipped_cpu_policy():
    """The README's WoI column names cpu_woi.pt: the evaluated actor must be that file's."""
    from woi.rl.checkpoint import SHIPPED_POLICY
    from woi.rl.policy import load_policy
    assert _eval_metadata(_script().RESULTS)["actor_sha256"] == load_policy(SHIPPED_POLICY).weights_sha256()


def test_the_29_dof_figures_are_of_the_shipped_file():
    """The README's 29-DoF column names paper_woi.pt: the evaluated actor must be that file's, not a run's neighbour."""
    from woi.rl.checkpoint import SHIPPED_PAPER_POLICY
    from woi.rl.policy import load_policy
    shipped = load_policy(SHIPPED_PAPER_POLICY).weights_sha256()
    for folder in (_script().PAPER_POLICY, _script().PAPER_PUSH):
        assert _eval_metadata(folder)["actor_sha256"] == shipped, folder
    push = _eval_metadata(_script().PAPER_PUSH)["eval"]
    assert push["push_interval_s"] > 0 and push["push_max_vel"] > 0   # PAPER_PUSH was pushed


def test_the_gait_reports_are_of_the_shipped_files():
    """The limitations' knee figures come from gait reports: each must be of the file the README names."""
    from woi.rl.checkpoint import SHIPPED_PAPER_POLICY, SHIPPED_POLICY
    from woi.rl.policy import load_policy
    gait = _script().GAIT
    for key, shipped in (("cpu", SHIPPED_POLICY), ("paper", SHIPPED_PAPER_POLICY)):
        report = json.loads(gait[key].read_text())
        assert report["actor_sha256"] == load_policy(shipped).weights_sha256(), gait[key]


def test_a_knee_gap_reads_as_a_limp_only_past_its_threshold(tmp_path):
    script = _script()
    report = tmp_path / "gait.json"
    for gaps, words, text in (([-0.2, -0.18], "taps and limps", "the right knee bent 0.18–0.20 rad more than the left"),
                              ([0.01, -0.03], "taps", "both knees alike")):
        rows = {f"mu={m}": {"leg_mean_angle_gap_rad": {"knee": g}} for m, g in zip((1, 2), gaps)}
        report.write_text(json.dumps(rows))
        assert script.gait_words(report) == words and text in script.limp(report)


def test_the_29_dof_limitation_names_each_missed_target():
    script = _script()
    paper, _ = script._load_paper_policy(1000, 0)
    met = {s: dict(r, E_succ=100.0, T_trial=6.0) for s, r in paper.items()}
    assert script.paper_shortfalls(met) == []
    missed = met | {"mu=0.5": dict(met["mu=0.5"], E_succ=99.4, T_trial=7.1),
                    "mu=0.1": dict(met["mu=0.1"], E_succ=97.0)}   # ice needs 97, not 99.5
    assert script.paper_shortfalls(missed) == ["99.4 % success on μ = 0.5 against 99.5",
                                               "T_trial 7.1 s on μ = 0.5 against 7"]


def test_check_mode_fails_on_a_stale_table(tmp_path, monkeypatch):
    script = _script()
    stale = README.read_text().replace("| μ = 0.1 | ", "| μ = 0.1 | 1", 1)
    copy = tmp_path / "README.md"
    copy.write_text(stale)
    monkeypatch.setattr(script, "README", copy)
    assert script.main(["--check"]) == 1
    assert script.main([]) == 0 and script.main(["--check"]) == 0
    assert copy.read_text() == README.read_text()


def test_missing_markers_are_one_clear_error():
    script = _script()
    with pytest.raises(SystemExit, match="results:begin"):
        script.replace_between_markers("no table here", {"results": "x"})


def test_readme_opens_with_the_two_commands_ci_runs():
    text = README.read_text()
    install_and_eval, tests = _commands(text)
    assert install_and_eval.startswith("pip install -e . && woi eval ")
    assert tests == "bash .ci/run"
    ci = (ROOT / ".ci" / "run").read_text()
    assert RERUN in text and re.search(rf"^{re.escape(RERUN)}$", ci, re.M), \
        "the README's test command and .ci/run's must be the same"


def test_readme_is_a_guide():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    for pattern in (r"\bsessions? \d", r"\bitems? \d", r"#\d+\b", r"issue's targets"):
        assert not re.search(pattern, text, re.I), pattern


def _slug(heading: str) -> str:
    # GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens.
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = path.read_text()
    return ({_slug(h) for h in re.findall(r"^#+ (.+)$", text, re.M)}
            | set(re.findall(r'<a id="([^"]+)"></a>', text)))


DOCS = [README, ROOT / "benchmarks" / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(doc):
    text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        assert path.exists(), f"{doc.relative_to(ROOT)}: {target} does not exist"
        if anchor and path.suffix == ".md":
            assert anchor in _anchors(path), f"{doc.relative_to(ROOT)}: no anchor #{anchor} in {file or doc.name}"
