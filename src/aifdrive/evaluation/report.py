"""Tables in the paper's layout (Markdown and LaTeX), our value beside the paper's in every cell where
the paper has one, the checks of the paper's orderings, and the files of the sweeps that hold them
(ablation.md/.tex, baseline.md/.tex, REPRODUCTION.md).

The paper's numbers come from ``data/paper_results.json`` (mean, standard error; ``null`` = no
successful run, printed "-" as in the paper).
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

from aifdrive import io as aio
from aifdrive.agents.registry import AGENTS, LABELS
from aifdrive.evaluation.metrics import METRICS, POOLED, SHORT
from aifdrive.world.params import MODES

MODE_LABELS = {
    "turning_back": "Turning-Back", "deceptive_accelerating": "Deceptive Accelerating", "sudden_stop": "Sudden Stop",
    "sudden_appearance": "Sudden Appearance", "hesitant": "Hesitant", "random": "Random mode", "none": "No pedestrian",
    POOLED: "All (5 modes pooled)",
}  # fmt: skip
PAPER_MODE_ORDER = ("turning_back", "deceptive_accelerating", "sudden_stop", "sudden_appearance", "hesitant")  # appendix C/D
ARROWS = {"pass_rate": "↑", "collision_rate": "↓", "pass_time_s": "↓", "min_distance_m": "↑", "min_ttc_s": "↑"}
TEX_ARROWS = {"↑": r"$\uparrow$", "↓": r"$\downarrow$"}
HEADERS = {"pass_rate": "PR", "collision_rate": "CR", "pass_time_s": "PT [s]", "min_distance_m": "MD [m]", "min_ttc_s": "TTC [s]"}
AblationRow = tuple[str, str, float, float, bool]  # (group, run label, rho_H, B0, conditional reset)


@lru_cache(maxsize=1)
def paper_results() -> dict:
    return json.loads(resources.files("aifdrive").joinpath("data/paper_results.json").read_text(encoding="utf-8"))


def _close(a: float, b: float) -> bool:
    return math.isclose(float(a), float(b), abs_tol=1e-9)


def paper_ablation(rho_h: float, b0: float) -> dict | None:
    """{mode or "all": paper metrics} of the ablation row (rho_H, B0), None when the paper has none."""
    out = {}
    for mode, rows in paper_results()["ablation"].items():
        for r in rows:
            if _close(r["rho_h"], rho_h) and _close(r["b0_presence"], b0):
                out[mode] = {m: r.get(m) for m in METRICS}
    return out or None


def paper_baseline(agent: str) -> dict | None:
    """{mode or "all": paper metrics} of a baseline table row, None for an agent the paper lacks."""
    out = {mode: rows[agent] for mode, rows in paper_results()["baseline"].items() if agent in rows}
    return out or None


def paper_reference(agent: str, agent_params: Mapping | None) -> tuple[dict | None, str]:
    """The paper's numbers comparable with a run, and where they come from. Active inference is looked up
    by its (rho_H, B0) in the ablation grid (Conditional Reset on); other agents in the baseline table."""
    if agent == "active_inference" and agent_params:
        belief, hyp = agent_params.get("belief", {}), agent_params.get("hyp", {})
        if not belief.get("use_conditional_reset", True) or not hyp.get("use_hypothesis_injection", True):
            return None, "the paper has no table for this ablation switch"
        ref = paper_ablation(hyp.get("rho_h", math.nan), belief.get("b0", math.nan))
        where = f"paper table 1 / appendix C (rho_H = {hyp.get('rho_h')}, B0 = {belief.get('b0')})"
        return ref, where if ref else f"the paper has no row for rho_H = {hyp.get('rho_h')}, B0 = {belief.get('b0')}"
    ref = paper_baseline(agent)
    return ref, ("paper table 3 / appendix D" if ref else f"the paper has no numbers for {agent!r}")


# ---- cells -------------------------------------------------------------------------------------


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def cell(ours: Mapping | None, paper, *, tex: bool = False, with_paper: bool = True) -> str:
    """``ours`` a metrics.mean_se dict (or None), ``paper`` [mean, se] (or None); the paper's value in
    brackets when the paper has a row here."""
    if ours is None:
        mine = "$-$" if tex else "-"
    else:
        pm = r" \pm " if tex else " ± "
        mine = _num(ours["mean"]) + ("" if ours["se"] is None else pm + _num(ours["se"]))
        mine = f"${mine}$" if tex else mine
    if not with_paper:
        return mine
    if paper is None:
        ref = "$-$" if tex else "-"
    else:
        ref = f"${paper[0]:.3f} \\pm {paper[1]:.3f}$" if tex else f"{paper[0]:.3f} ± {paper[1]:.3f}"
    return f"{mine} {{\\scriptsize ({ref})}}" if tex else f"{mine} ({ref})"


def _row_cells(summary: Mapping | None, paper: Mapping | None, tex: bool) -> list[str]:
    has_paper = paper is not None
    return [cell((summary or {}).get(m), (paper or {}).get(m), tex=tex, with_paper=has_paper) for m in METRICS]


def table(rows: Sequence[tuple[Sequence[str], Mapping | None, Mapping | None]], label_headers: Sequence[str],
          *, breaks: Sequence[int] = (), caption: str = "") -> tuple[str, str]:  # fmt: skip
    """(Markdown, LaTeX) of rows ``(label cells, our summary of a mode, the paper's metrics or None)``;
    a horizontal rule before each index in ``breaks``. Our n (runs) and t/o (runs that timed out, which
    count as passes for PR) are columns of their own: the paper reports neither."""
    heads = [f"{HEADERS[m]} {ARROWS[m]}" for m in METRICS]
    md = [f"| {' | '.join([*label_headers, 'n', 't/o', *heads])} |", f"|{'---|' * (len(label_headers) + 2 + len(heads))}"]
    tex = [
        r"\begin{table*}", rf"  \caption{{{_tex_escape(caption)}}}" if caption else "",
        rf"  \begin{{tabular}}{{{'l' * len(label_headers)} r r {'c ' * len(heads)}}}", r"  \toprule",
        "  " + " & ".join([*(_tex_escape(h) for h in label_headers), "$n$", "t/o",
                           *(rf"\textbf{{{SHORT[m]}}} {TEX_ARROWS[ARROWS[m]]}" for m in METRICS)]) + r" \\",
        r"  \midrule",
    ]  # fmt: skip
    for i, (labels, ours, paper) in enumerate(rows):
        n, to = (str((ours or {}).get(k, 0)) for k in ("n_episodes", "n_timed_out"))
        if i in breaks:  # Markdown has no rules inside a table: only the LaTeX shows the groups
            tex.append(r"  \midrule")
        md.append(f"| {' | '.join([*labels, n, to, *_row_cells(ours, paper, False)])} |")
        tex.append("  " + " & ".join([*(_tex_escape(x) for x in labels), n, to, *_row_cells(ours, paper, True)]) + r" \\")
    tex += [r"  \bottomrule", r"  \end{tabular}", r"\end{table*}"]
    return "\n".join(md) + "\n", "\n".join(x for x in tex if x) + "\n"


def _tex_escape(s: str) -> str:
    for a, b in (("_", r"\_"), ("%", r"\%"), ("&", r"\&"), ("±", r"$\pm$")):
        s = s.replace(a, b)
    return s.replace(r"ρ\_H", r"$\rho_H$").replace("B0", r"$B_0(z_p)$")


LEGEND = (
    "Cells: ours as mean ± standard error (the paper's value in brackets where the paper has one; "
    "- = no successful run). n runs, t/o of them timed out (a pass for PR, no pass time). PR/CR over all "
    "runs; PT over runs that reached the goal; MD, TTC over runs without a collision (TTC capped at 10 s)."
)


# ---- the tables of one run and of the paper's experiments ---------------------------------------


def run_table(by_mode: Mapping, modes: Sequence[str], paper: Mapping | None, title: str) -> tuple[str, str]:
    """One run: a row per mode and the pooled row (beside the paper's only when all five modes are pooled;
    left out when it would repeat a single mode's row)."""
    pooled = [m for m in modes if m in PAPER_MODE_ORDER]
    keys = [m for m in modes if by_mode.get(m)]
    rows = [([MODE_LABELS.get(m, m)], by_mode[m], (paper or {}).get(m)) for m in keys]
    if by_mode.get(POOLED) and len(pooled) > 1:
        full = set(pooled) == set(PAPER_MODE_ORDER)
        label = MODE_LABELS[POOLED] if full else f"Pooled ({len(pooled)} of 5 modes)"
        rows.append(([label], by_mode[POOLED], (paper or {}).get(POOLED) if full else None))
    md, tex = table(rows, ["Mode"], breaks=[len(rows) - 1] if len(rows) > len(keys) else [], caption=title)
    return f"### {title}\n\n{md}\n{LEGEND}\n", tex


def field_table(by_field: Mapping[str, Sequence[Mapping]]) -> str:
    """A suite run broken down by world field (``metrics.summarize_by_bins``): a row per bin, the behaviour
    modes' episodes pooled."""
    out = ["| field | bin | runs | CR | timeouts | PT [s] |", "|---|---|---|---|---|---|"]
    for name, bins in by_field.items():
        for b in bins:
            cr = f"{b['collision_rate']['mean']:.3f}" if b["n"] else "-"
            pt = f"{b['pass_time_s']['mean']:.2f}" if b["n"] and b.get("pass_time_s") else "-"
            out.append(f"| {name} | {b['lo']:g}-{b['hi']:g} | {b['n']} | {cr} | {b.get('n_timed_out', 0)} | {pt} |")
    return "\n".join(out) + "\n"


def baseline_table(summaries: Mapping[str, Mapping], mode: str) -> tuple[str, str]:
    """The paper's table 3 (``mode`` = "all") or an appendix-D table: a row per agent."""
    agents = [a for a in AGENTS if a in summaries]
    rows = [([LABELS[a]], (summaries[a] or {}).get(mode), (paper_baseline(a) or {}).get(mode)) for a in agents]
    title = f"Comparison with the baselines ({MODE_LABELS.get(mode, mode)})"
    md, tex = table(rows, ["Method"], breaks=[len(rows) - 1] if "active_inference" in agents and len(rows) > 1 else [],
                    caption=title)  # fmt: skip
    return f"### {title}\n\n{md}\n{LEGEND}\n", tex


def ablation_table(configs: Sequence[AblationRow], summaries: Mapping[str, Mapping], mode: str) -> tuple[str, str]:
    """The paper's table 1 (``mode`` = "all") or an appendix-C table. ``configs``: (group, run label,
    rho_H, B0, conditional reset) in row order; a rule where the group changes (rho_H sweep, B0 sweep,
    reset switch). A run may appear in two groups, as the paper's shared row does."""
    rows, breaks = [], []
    for i, (group, label, rho, b0, reset) in enumerate(configs):
        if i and group != configs[i - 1][0]:
            breaks.append(i)
        paper = (paper_ablation(rho, b0) or {}).get(mode) if reset else None
        rows.append(([f"{rho:g}", f"{b0:g}", "on" if reset else "off"], (summaries.get(label) or {}).get(mode), paper))
    title = f"Influence of B0 and ρ_H ({MODE_LABELS.get(mode, mode)})"
    md, tex = table(rows, ["ρ_H", "B0", "Cond. reset"], breaks=breaks, caption=title)
    return f"### {title}\n\n{md}\n{LEGEND}\n", tex


# ---- the paper's orderings ----------------------------------------------------------------------


def _cr(summary: Mapping | None) -> float | None:
    s = (summary or {}).get(POOLED) or {}
    return (s.get("collision_rate") or {}).get("mean")


def falls(values: Sequence[float | None]) -> bool | str | None:
    """True when strictly decreasing, "ties" when only non-increasing, False otherwise, None when a value
    is missing. (No significance test: with few runs, read it beside the standard errors.)"""
    if any(v is None for v in values) or len(values) < 2:
        return None
    if all(a > b for a, b in zip(values, values[1:])):
        return True
    return "ties" if all(a >= b for a, b in zip(values, values[1:])) else False


def orderings(baseline: Mapping[str, Mapping], rho_sweep: Sequence[Mapping], b0_sweep: Sequence[Mapping]) -> list[dict]:
    """The paper's claims on pooled CR: Reactive > Rule-based > PPO-LSTM > ours; CR falls as rho_H rises
    (B0 = 0.8) and as B0 rises (rho_H = 0.3). Each: {"claim", "values", "holds" (None = not run)}."""
    agents = list(AGENTS)  # the paper's table order is its order of falling CR
    base = [_cr(baseline.get(a)) for a in agents]
    rho = [_cr(s) for s in rho_sweep]
    b0 = [_cr(s) for s in b0_sweep]
    return [
        {"claim": "CR: " + " > ".join(LABELS[a] for a in agents), "values": dict(zip(agents, base)), "holds": falls(base)},
        {"claim": "CR falls as rho_H rises (0, 0.1, 0.3, 0.8; B0 = 0.8)", "values": rho, "holds": falls(rho)},
        {"claim": "CR falls as B0 rises (0, 0.2, 0.4, 0.8; rho_H = 0.3)", "values": b0, "holds": falls(b0)},
    ]  # fmt: skip


def orderings_md(items: Sequence[Mapping]) -> str:
    fmt = lambda v: "-" if v is None else f"{v:.3f}"
    lines = ["| paper's claim | our pooled CR | holds |", "|---|---|---|"]
    for it in items:
        vals = it["values"]
        shown = ", ".join(f"{k} {fmt(v)}" for k, v in vals.items()) if isinstance(vals, dict) else ", ".join(fmt(v) for v in vals)
        holds = {True: "yes", "ties": "only with ties", False: "**no**", None: "not run"}[it["holds"]]
        lines.append(f"| {it['claim']} | {shown} | {holds} |")
    return "\n".join(lines) + "\n"


# ---- the files of the sweeps ----------------------------------------------------------------------

def mode_order(modes: Sequence[str]) -> list[str]:
    """The tables of a sweep: the pooled one (when there are behaviour modes), those modes in the
    paper's order, then any other mode."""
    behaviour = [m for m in PAPER_MODE_ORDER if m in modes]
    return ([POOLED] if behaviour else []) + behaviour + [m for m in modes if m not in MODES]


def _write_pair(out_dir: Path, name: str, parts: Sequence[tuple[str, str]]) -> str:
    """``name.md`` and ``name.tex`` of (Markdown, LaTeX) tables; the Markdown."""
    md = "\n".join(p[0] for p in parts)
    aio.atomic_write_text(Path(out_dir) / f"{name}.md", md)
    aio.atomic_write_text(Path(out_dir) / f"{name}.tex", "\n".join(p[1] for p in parts))
    return md


def write_ablation_tables(out_dir: Path, configs: Sequence[AblationRow], summaries: Mapping[str, Mapping],
                          modes: Sequence[str]) -> str:  # fmt: skip
    """ablation.md / ablation.tex: an ``ablation_table`` per mode of ``mode_order(modes)``."""
    return _write_pair(out_dir, "ablation", [ablation_table(configs, summaries, m) for m in mode_order(modes)])


def write_baseline_tables(out_dir: Path, baseline: Mapping[str, Mapping]) -> str:
    """baseline.md / baseline.tex: a ``baseline_table`` per mode (pooled first)."""
    return _write_pair(out_dir, "baseline", [baseline_table(baseline, m) for m in mode_order(MODES)])


def reproduction_md(baseline: Mapping[str, Mapping], ablation: Mapping[str, Mapping], configs: Sequence[AblationRow],
                    runs: Mapping[str, Any], *, wall_s: float, totals: Mapping, estimate_s: float,
                    episodes_per_mode: int, extra: Mapping, workers: int,
                    world: Mapping | None = None, frontier_md: str | None = None) -> str:  # fmt: skip
    """REPRODUCTION.md. ``baseline``/``ablation``: {agent / run label: summary by mode}; ``configs``: the
    ablation rows (the "rho" and "b0" groups are the sweeps the orderings check); ``runs``: {name:
    RunResult}; ``totals``: ``sweeps.throughput`` of the runs; ``estimate_s``: the wall time at 120
    episodes per mode; ``world``: the world overrides of every run (none: the paper's world);
    ``frontier_md``: a frontier run's dominance statement (``frontier.comparison_md``), when one is given."""
    t = totals
    rho = [ablation.get(label) for group, label, *_ in configs if group == "rho"]
    b0 = [ablation.get(label) for group, label, *_ in configs if group == "b0"]
    lines = [
        "# Reproduction of the paper's tables",
        "",
        f"{episodes_per_mode} episodes per behaviour mode ({5 * episodes_per_mode} per row; the paper: 120 / 600)"
        + (f"; active-inference overrides {dict(extra)} (not the paper's configuration)" if extra else "")
        + (f"; world overrides {dict(world)} (not the paper's world)" if world else "") + ".",
        "",
        f"- wall time of this call: {wall_s:.0f} s; over all calls that produced these runs: {t['wall_s']:.0f} s for "
        f"{t['episodes']} episodes ({t['episodes'] / t['wall_s']:.3f} episodes/s)" if t["wall_s"] else f"- wall time {wall_s:.0f} s",
        f"- batch compute {t['compute_s_per_episode']:.2f} s per episode slot; {t['n_compiles']} compilations of the batch function, {t['compile_s']:.0f} s "
        f"({t['xla_compiles']} XLA compilations in all, {t['xla_cache_hits']} of them from the persistent cache)",
        f"- estimated wall time at 120 episodes per mode with {workers} worker(s) like these: {estimate_s / 3600:.1f} h",
        f"- git revision {aio.git_revision()}",
        "",
        "## The paper's orderings",
        "",
        orderings_md(orderings(baseline, rho, b0)),
        "## Comparison with the baselines (paper table 3, appendix D)",
        "",
        *(baseline_table(baseline, m)[0] for m in mode_order(MODES)),
        "## Ablation (paper table 1, appendix C)",
        "",
        *(ablation_table(configs, ablation, m)[0] for m in mode_order(MODES)),
        *(["## The safety-efficiency frontier (paper section 4.4)", "", frontier_md] if frontier_md else []),
        "## Runs",
        "",
        "| run | status | episodes | wall s | episodes/s |",
        "|---|---|---|---|---|",
        *(f"| {k} | {r.manifest['status']} | {len(r.rows)} | {r.manifest['execution']['wall_s']:.0f} | "
          f"{r.manifest['execution'].get('episodes_per_s') or 0:.3f} |" for k, r in runs.items()),
        "",
    ]  # fmt: skip
    return "\n".join(lines)
