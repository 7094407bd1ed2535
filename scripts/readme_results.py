"""Write the README's results table from the committed evaluation files, so that no figure in it is typed by hand.

    python scripts/readme_results.py            # rewrite the table between the markers in README.md
    python scripts/readme_results.py --check    # exit 1 if README.md's table differs from the files

It reads `results/episodes_1000/table2.json` (success, slip, distance and T_trial of every method with the paper's
figure beside each), each method's `results_<method>.json` there (the checkpoint, its iteration and env steps,
and the evaluation's protocol) and the 29-DoF policy's files of the same protocol (`PAPER_POLICY`), and replaces
what lies between `<!-- results:begin -->` and `<!-- results:end -->` (the table) and between
`<!-- limitations:begin -->` and `<!-- limitations:end -->` (the figures of the shortfalls).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from woi.eval.metrics import FALL_CAUSES

ROOT = Path(__file__).resolve().parents[1]
# Every shipped policy on the paper's suite; WoI's row is src/woi/checkpoints/cpu_woi.pt (test_readme checks it).
RESULTS = ROOT / "results" / "episodes_1000"
LOSO_BACKBONE = ROOT / "data" / "real_photos" / "loso_backbone.json"   # scripts/loso_backbone.py
REAL_PHOTOS = ROOT / "data" / "real_photos" / "manifest.jsonl"       # scripts/fetch_real_photos.py
# The 29-DoF policy src/woi/checkpoints/paper_woi.pt (its recipe's 16150; test_readme checks the actor's digest):
# `woi eval CKPT --preset paper --episodes 1000 --scenarios paper --num-envs 200 --out PAPER_POLICY`.
PAPER_POLICY = ROOT / "results" / "paper_ft4" / "eval1000_16150"
# The same file pushed (`--push 5 0.5 --scenarios mu=1.0 --episodes 300 --seed 1 --out PAPER_PUSH`): a G1 owner's
# question that the paper's suite does not ask.
PAPER_PUSH = ROOT / "results" / "paper_ft4" / "eval300_16150_push_seed1"
# `python scripts/gait_report.py CKPT --mu 1.0 0.5 0.1` of each shipped policy: whether it walks symmetrically
# (test_readme checks that each is of the shipped file).
GAIT = {"cpu": ROOT / "results" / "symmetry" / "gait_cpu_woi.json",
        "paper": ROOT / "results" / "symmetry" / "gait_paper_woi.json"}
README = ROOT / "README.md"
BLOCKS = ("results", "limitations")   # <!-- NAME:begin --> … <!-- NAME:end --> in README.md

# The table's columns: the shipped policy and the two baselines of the paper's Table 2.
METHODS = (("woi", "WoI"), ("leggedgym", "LeggedGym-style"), ("dwl", "DWL-style"))
SCENARIOS = ("mu=0.1", "mu=0.2", "mu=0.3", "mu=0.5", "mu=0.8", "mu=1.0", "1.0->0.1", "1.0->0.3")


def scenario_label(name: str) -> str:
    if name.startswith("mu="):
        return f"μ = {name[3:]}"
    return name.replace("->", " → ")


def cell(value: float | None, paper: float | None, unit: str = "", digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        text = "–"
    else:
        text = f"{value:.{digits}f}{unit}"
    return text if paper is None else f"{text} ({paper:g})"


def _load(results_dir: Path) -> tuple[dict, dict]:
    table = json.loads((results_dir / "table2.json").read_text())
    rows = {(r["method"], r["scenario"]): r for r in table["rows"]}
    meta = {m: json.loads((results_dir / f"results_{m}.json").read_text())["metadata"] for m, _ in METHODS}
    missing = [f"{m} {s}" for m, _ in METHODS for s in SCENARIOS if (m, s) not in rows]
    if missing:
        raise SystemExit(f"{results_dir / 'table2.json'}: no row for {', '.join(missing)}")
    episodes = {rows[(m, s)]["n_episodes"] for m, _ in METHODS for s in SCENARIOS}
    seeds = {meta[m]["eval"]["seed"] for m, _ in METHODS}
    if len(episodes) != 1 or len(seeds) != 1:
        raise SystemExit(f"{results_dir}: the methods were evaluated on different protocols "
                         f"(episodes {sorted(episodes)}, seeds {sorted(seeds)})")
    return rows, meta


def _load_paper_policy(n: int, seed: int) -> tuple[dict, dict]:
    """The 29-DoF policy's rows by scenario and its metadata, refused unless on the table's protocol."""
    rows = {r["scenario"]: r for r in json.loads((PAPER_POLICY / "table2.json").read_text())["rows"]}
    meta = json.loads((PAPER_POLICY / "results_woi.json").read_text())["metadata"]
    missing = [s for s in SCENARIOS if s not in rows]
    if missing or {rows[s]["n_episodes"] for s in SCENARIOS} != {n} or meta["eval"]["seed"] != seed:
        raise SystemExit(f"{PAPER_POLICY}: not the table's protocol ({n} episodes, seed {seed}, every scenario)")
    return rows, meta


def render_table(results_dir: Path = RESULTS) -> str:
    rows, meta = _load(results_dir)
    episodes = {rows[(m, s)]["n_episodes"] for m, _ in METHODS for s in SCENARIOS}
    seeds = {meta[m]["eval"]["seed"] for m, _ in METHODS}
    (n,), (seed,) = episodes, seeds
    paper, paper_meta = _load_paper_policy(n, seed)
    labels = [METHODS[0][1], "WoI 29-DoF", *(label for _, label in METHODS[1:])]
    head = "| scenario | " + " | ".join(f"{label} success %" for label in labels) + " | WoI / 29-DoF E_slip % |"
    lines = [head, "|---|" + "---:|" * (len(labels) + 1)]
    for s in SCENARIOS:
        succ = [cell(rows[(m, s)]["E_succ"], rows[(m, s)]["E_succ_paper"]) for m, _ in METHODS]
        succ.insert(1, cell(paper[s]["E_succ"], None))
        woi = rows[("woi", s)]
        slip = f"{cell(woi['E_slip'], None)} / {cell(paper[s]['E_slip'], woi['E_slip_paper'])}"
        lines.append(f"| {scenario_label(s)} | " + " | ".join(succ) + f" | {slip} |")
    trial = [cell(rows[(m, "mu=1.0")]["T_trial"], rows[(m, "mu=1.0")]["T_trial_paper_table1"], " s")
             for m, _ in METHODS]
    trial.insert(1, cell(paper["mu=1.0"]["T_trial"], None, " s"))
    lines.append("| T_trial on μ = 1.0 | " + " | ".join(trial) + " | |")

    def steps(m: str) -> str:
        return f"{meta[m]['env_steps'] / 1e6:.1f}M env steps"

    woi = meta["woi"]
    lines += ["", f"{n} episodes per scenario, seed {seed}; the paper's figure in brackets. WoI is "
              f"`cpu_woi.pt` (iteration {woi['iteration']}, {steps('woi')}), WoI 29-DoF "
              f"`paper_woi.pt` (all 29 joints, {paper_meta['env_steps'] / 1e6:.1f}M env "
              f"steps), beside "
              + ", ".join(f"`{Path(meta[m]['checkpoint']).name}` ({steps(m)})" for m, _ in METHODS[1:])
              + ". Every metric of every method: `results/episodes_1000/table2.md`; of the 29-DoF policy: "
              f"`{(PAPER_POLICY / 'table2.md').relative_to(ROOT)}`."]
    return "\n".join(lines)


def render_limitations(results_dir: Path = RESULTS) -> str:
    rows, meta = _load(results_dir)
    woi = {s: rows[("woi", s)] for s in SCENARIOS}
    protocol = meta["woi"]["eval"]
    slips = [r["E_slip"] for r in woi.values()]
    paper_slips = [r["E_slip_paper"] for r in woi.values() if r["E_slip_paper"] is not None]
    stance = [r["T_stance_median"] for r in woi.values()]
    ice, step, grip = woi["mu=0.1"], woi["1.0->0.1"], woi["mu=1.0"]
    loso = json.loads(LOSO_BACKBONE.read_text())
    held_out = [fold["result"]["mae"] for fold in loso["folds"]]
    surfaces = {json.loads(line)["surface"] for line in REAL_PHOTOS.read_text().splitlines() if line.strip()}
    paper, paper_meta = _load_paper_policy(ice["n_episodes"], protocol["seed"])
    push = json.loads((PAPER_PUSH / "results_woi.json").read_text())
    return "\n".join((
        f"- **Ice is below the paper**: {ice['E_succ']:.1f} / {step['E_succ']:.1f} % success on μ = 0.1 / 1.0 → 0.1 "
        f"against {ice['E_succ_paper']:g} / {step['E_succ_paper']:g} %, and a retrain is less sure: its last stage is "
        "a draw, so pick among its checkpoints with `woi select`.",
        f"- **Friction-aware, but it {gait_words(GAIT['cpu'])}**: its estimator tracks the floor (mean μ_est "
        f"{ice['mu_est_mean']:.2f} on "
        f"μ = 0.1 to {grip['mu_est_mean']:.2f} on 1.0) and it walks faster where friction allows "
        f"({ice['v_forward']:.2f} m/s on μ = 0.1 to {grip['v_forward']:.2f} on 1.0 when told "
        f"{protocol['command'][0]:g} m/s; T_trial {grip['T_trial']:.1f} s on μ = 1.0 against "
        f"{grip['T_trial_paper_table1']:g} s), on a tapping gait: median stance {span(stance, '.2f')} s, E_slip "
        f"{span(slips, '.0f')} % against {min(paper_slips):g}–{max(paper_slips):g} %, {limp(GAIT['cpu'])} "
        "([the record](docs/training/estimator.md); [the limp](docs/training/gait.md#item-79)).",
        f"- **The light predictors are not yet real-world sensors**: real photos cover {len(surfaces)} of the 10 "
        "surfaces, and on "
        "photo sources they never trained on both miss every target; the better, a frozen ImageNet backbone "
        f"(`--backend backbone`), reads them with MAE {min(held_out):.2f}–{max(held_out):.2f} (pooled "
        f"{loso['pooled_held_out_mae']:.2f}) against a target of 0.12 ([leave-one-source-out results]"
        "(data/real_photos/loso_results.md)); where unsure, the 1 Hz service passes a conservative μ.",
        _paper_bullet(paper, paper_meta, push),
        "- **Not run on hardware**: the robot bridge is tested against a fake G1 over loopback DDS, Qwen2.5-VL-7B only "
        "as a tiny random config.",
    ))


# The 29-DoF policy's targets: success on ice, success elsewhere, T_trial where friction allows (5 m at 1 m/s).
PAPER_ICE_CELLS, PAPER_ICE_SUCCESS, PAPER_SUCCESS = ("mu=0.1", "1.0->0.1"), 97.0, 99.5
PAPER_FAST_CELLS, PAPER_T_TRIAL_S = ("mu=0.5", "mu=0.8", "mu=1.0"), 7.0


LIMP_KNEE_GAP_RAD = 0.05   # mean knee angles further apart than this, left against mirrored right, read as a limp


def knee_gaps(gait_report: Path) -> list[float]:
    """Left minus right mean knee angle per μ of a scripts/gait_report.py output."""
    report = json.loads(gait_report.read_text())
    return [r["leg_mean_angle_gap_rad"]["knee"] for k, r in report.items() if k.startswith("mu=")]


def limps(gaps: list[float]) -> bool:
    return max(abs(g) for g in gaps) > LIMP_KNEE_GAP_RAD


def gait_words(gait_report: Path) -> str:
    return "taps and limps" if limps(knee_gaps(gait_report)) else "taps"


def limp(gait_report: Path) -> str:
    """Which knee the walk keeps more bent, and by how much, over the report's μ."""
    gaps = knee_gaps(gait_report)
    if not limps(gaps):
        return f"with both knees alike (within {LIMP_KNEE_GAP_RAD:g} rad)"
    bent, straight = ("right", "left") if sum(gaps) < 0 else ("left", "right")
    return f"with the {bent} knee bent {span([abs(g) for g in gaps], '.2f')} rad more than the {straight} on average"


def span(values: list[float], fmt: str) -> str:
    """'a–b', or 'a' where every value rounds alike."""
    low, high = format(min(values), fmt), format(max(values), fmt)
    return low if low == high else f"{low}–{high}"


def paper_shortfalls(paper: dict) -> list[str]:
    """The 29-DoF policy's missed targets, each with its figure, in the table's scenario order."""
    out = []
    for s in SCENARIOS:
        need = PAPER_ICE_SUCCESS if s in PAPER_ICE_CELLS else PAPER_SUCCESS
        if paper[s]["E_succ"] < need:
            out.append(f"{paper[s]['E_succ']:.1f} % success on {scenario_label(s)} against {need:g}")
    out += [f"T_trial {paper[s]['T_trial']:.1f} s on {scenario_label(s)} against {PAPER_T_TRIAL_S:g}"
            for s in PAPER_FAST_CELLS if paper[s]["T_trial"] > PAPER_T_TRIAL_S]
    return out


def push_sentence(push: dict) -> str:
    """How often the pushed policy stayed up, per scenario, and the push: from a `woi eval --push` results file."""
    cfg = push["metadata"]["eval"]
    rows = push["results"]["woi"]
    stays = ", ".join(f"{r['E_surv']:.1f} % on {scenario_label(s)}" for s, r in rows.items())
    n = {r["n_episodes"] for r in rows.values()}.pop()
    causes = {c: sum(r[f"E_fall_{c}"] for r in rows.values()) for c in FALL_CAUSES}
    worst = max(causes, key=causes.get)
    fell = f", its falls mostly {worst.replace('_', ' ')}s" if causes[worst] > 0 else ""
    return (f"Pushed {cfg['push_max_vel']:g} m/s every {cfg['push_interval_s']:g} s it stays up in {stays} "
            f"({n} episodes){fell}")


def _paper_bullet(paper: dict, paper_meta: dict, push: dict) -> str:
    missed = paper_shortfalls(paper)
    succ = [paper[s]["E_succ"] for s in SCENARIOS]
    stance = [paper[s]["T_stance_median"] for s in SCENARIOS]
    slips = [paper[s]["E_slip"] for s in SCENARIOS]
    fast = [paper[s]["T_trial"] for s in PAPER_FAST_CELLS]
    verdict = f"T_trial is {span(fast, '.1f')} s from μ = 0.5 and success {span(succ, '.1f')} % on every cell"
    if missed:
        verdict += f"; it misses {'a target' if len(missed) == 1 else f'{len(missed)} targets'}: {', '.join(missed)}"
    headline = "is near its targets, not at them" if missed else f"meets its targets but {gait_words(GAIT['paper'])}"
    return (f"- **The 29-DoF policy {headline}"
            "**: `paper_woi.pt` drives all 29 joints (the friction-aware cpu policy widened and continued on the "
            f"`paper` physics on this CPU: {paper_meta['env_steps'] / 1e6:.1f}M env steps and "
            f"{paper_meta['wall_seconds'] / 3600:.1f} h of training in all). Its estimator tracks μ (mean μ_est "
            f"{paper['mu=0.1']['mu_est_mean']:.2f} on μ = 0.1 to {paper['mu=1.0']['mu_est_mean']:.2f} on 1.0). "
            f"{verdict}. {push_sentence(push)}. It taps (median stance {span(stance, '.2f')} s, E_slip "
            f"{span(slips, '.0f')} %), {limp(GAIT['paper'])} ([the record](docs/training/paper.md)).")


def render(results_dir: Path = RESULTS) -> dict[str, str]:
    """Each marked block of the README, by name."""
    return {"results": render_table(results_dir), "limitations": render_limitations(results_dir)}


def replace_between_markers(text: str, blocks: dict[str, str]) -> str:
    for name, content in blocks.items():
        begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
        if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
            raise SystemExit(f"README.md needs one {begin} … {end} pair")
        start, stop = text.index(begin) + len(begin), text.index(end)
        text = text[:start] + "\n" + content + "\n" + text[stop:]
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if README.md's figures are not what the files give")
    args = ap.parse_args(argv)
    text = README.read_text()
    new = replace_between_markers(text, render())
    if args.check:
        if new != text:
            print("README.md's results differ from results/episodes_1000/: "
                  "run python scripts/readme_results.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        README.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
