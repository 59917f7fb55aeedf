"""The paper's Tables 1 and 4 from a sweep's ``metrics.json`` files (any launcher).

* ``table1``: every (correspondence extractor, PnP head) cell, ADD(-S)@0.1d in % per object
  (objects as columns, "(s)" for the symmetric ones, Mean last), extractors in the paper's
  order (DGECN, PVNet, SegDriven, GDR-Net) and heads in its order within each row block.
* ``table4``: DGECN's depth ablation, (extractor depth, DG-PnP depth) on/off against ADD(-S)@0.1d
  and AUC of ADD-S.

Each is written as Markdown, CSV and a LaTeX tabular; when the sweep ran on LM-O (``data=lmo``)
the paper's own numbers follow in a second block for reference.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["EXTRACTOR_ORDER", "PAPER_TABLE1", "PAPER_TABLE4", "table1_rows", "table4_rows", "write_table1", "write_table4"]

EXTRACTOR_ORDER = ["dgecn", "pvnet", "segdriven", "gdrnet"]
EXTRACTOR_LABELS = {"dgecn": "DGECN", "pvnet": "PVNet", "segdriven": "SegDriven", "gdrnet": "GDR-Net"}
TABLE1_HEADS = ["dgpnp", "pointnet", "patch", "ransac_epnp", "bpnp"]
HEAD_LABELS = {"dgpnp": "DG-PnP", "pointnet": "PointNet-like PnP", "patch": "Patch-PnP", "ransac_epnp": "RANSAC-based PnP", "bpnp": "BPnP",
               "pvnet_uncertainty": "PVNet uncertainty PnP", "cluster": "mean-shift + LM", "dgpnp_paper": "DG-PnP (paper's I/O)"}

LMO_OBJECTS = ["ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"]
# Table 1 of the paper (LM-O, ADD(-S)@0.1d %): per extractor and head, the 8 objects then Mean
PAPER_TABLE1 = {
    ("dgecn", "dgpnp"): [54.3, 75.9, 22.4, 77.5, 51.2, 57.8, 66.9, 63.2, 58.7],
    ("dgecn", "pointnet"): [44.4, 71.3, 18.5, 71.6, 48.6, 51.3, 59.1, 60.3, 53.1],
    ("dgecn", "patch"): [51.2, 74.6, 21.6, 73.4, 48.5, 56.9, 65.1, 61.4, 56.6],
    ("dgecn", "ransac_epnp"): [41.3, 66.5, 14.3, 65.4, 44.1, 48.9, 55.4, 56.2, 49.0],
    ("dgecn", "bpnp"): [46.2, 73.3, 19.5, 72.4, 46.2, 52.1, 61.4, 56.2, 53.4],
    ("pvnet", "dgpnp"): [23.4, 68.9, 23.2, 72.2, 27.8, 55.1, 53.2, 47.2, 46.4],
    ("pvnet", "pointnet"): [19.2, 65.1, 18.9, 69.0, 25.3, 52.0, 51.4, 45.6, 43.3],
    ("pvnet", "patch"): [14.4, 55.3, 14.9, 68.2, 22.1, 45.9, 49.4, 41.3, 38.9],
    ("pvnet", "ransac_epnp"): [15.8, 63.3, 16.7, 65.7, 25.2, 50.3, 49.6, 36.1, 40.8],
    ("pvnet", "bpnp"): [21.4, 45.3, 12.7, 64.3, 21.4, 42.1, 44.5, 38.7, 36.3],
    ("segdriven", "dgpnp"): [17.5, 51.4, 15.9, 57.9, 20.6, 31.8, 43.2, 39.6, 34.7],
    ("segdriven", "pointnet"): [14.8, 45.5, 12.1, 54.6, 18.3, 30.2, 45.8, 37.4, 32.3],
    ("segdriven", "patch"): [9.8, 36.9, 14.6, 57.3, 11.6, 28.3, 42.3, 32.4, 28.4],
    ("segdriven", "ransac_epnp"): [12.1, 39.9, 8.2, 45.2, 17.2, 22.1, 35.8, 36.0, 27.0],
    ("segdriven", "bpnp"): [15.6, 47.8, 14.5, 51.3, 14.8, 30.5, 26.4, 32.1, 29.1],
    ("gdrnet", "dgpnp"): [37.5, 78.5, 26.8, 70.6, 42.9, 56.8, 50.4, 56.4, 52.5],
    ("gdrnet", "pointnet"): [17.9, 65.3, 18.6, 62.8, 31.5, 48.6, 36.7, 49.2, 41.3],
    ("gdrnet", "patch"): [39.3, 79.2, 23.5, 71.3, 44.4, 58.2, 49.3, 58.7, 53.0],
    ("gdrnet", "ransac_epnp"): [20.9, 67.5, 23.9, 66.1, 34.9, 53.4, 42.3, 54.3, 45.4],
    ("gdrnet", "bpnp"): [35.5, 74.2, 21.5, 67.4, 36.9, 51.4, 45.8, 51.1, 48.0],
}
# Table 4 (LM-O): (extractor depth, DG-PnP depth) -> (ADD(-S) %, AUC of ADD-S %)
PAPER_TABLE4 = {(True, True): (58.7, 90.9), (True, False): (53.2, 83.5), (False, True): (50.6, 81.3), (False, False): (41.3, 75.3)}


# conf/depth_ablation/<choice>.yaml -> (extractor depth, DG-PnP depth)
DEPTH_CELLS = {"both": (True, True), "extractor_only": (True, False), "pnp_only": (False, True), "none": (False, False)}


def _overrides(run: dict[str, Any]) -> dict[str, str]:
    return dict(o.lstrip("+").split("=", 1) for o in run.get("overrides", []) if "=" in o)


def _bool(v: Any, default: bool) -> bool:
    if v is None:
        return default
    return str(v).strip().lower() in ("true", "1", "yes")


def _cell_key(extractor: str, head: str) -> tuple[int, int, str, str]:
    e = EXTRACTOR_ORDER.index(extractor) if extractor in EXTRACTOR_ORDER else len(EXTRACTOR_ORDER)
    h = TABLE1_HEADS.index(head) if head in TABLE1_HEADS else len(TABLE1_HEADS)
    return (e, h, extractor, head)


def table1_rows(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``{"objects": [labels], "symmetric": [labels], "data": name, "rows": [{"extractor",
    "pnp", "values": {object: %}, "mean": %}]}``: one row per job (its first test condition)."""
    rows, objects, symmetric, data = [], [], set(), None
    for run in runs:
        ch = run.get("choices", {})
        if "extractor" not in ch or "pnp" not in ch:
            raise ValueError(f"{run['run_dir']}/metrics.json has no choices.extractor / choices.pnp: was it written by train.py?")
        conds = run.get("per_condition") or []
        if not conds:
            raise ValueError(f"{run['run_dir']}/metrics.json has no test result (per_condition)")
        c = conds[0]
        values = {o: v["ad_0.1d"] for o, v in c.get("per_object", {}).items()}
        for o in values:
            if o not in objects:
                objects.append(o)
        symmetric |= set(run.get("symmetric", []))
        data = data or ch.get("data")
        rows.append({"extractor": ch["extractor"], "pnp": ch["pnp"], "values": values, "mean": c["add_recall_0.1d"], "run_dir": run["run_dir"],
                     **{k: c.get(k) for k in SUMMARY_KEYS}})
    rows.sort(key=lambda r: _cell_key(r["extractor"], r["pnp"]))
    return {"objects": objects, "symmetric": sorted(symmetric), "data": data, "rows": rows}


# the finer measures of each cell (the second block of table1.md, table1_summary.csv): they still
# separate cells whose recalls at 0.1 d are small (short CPU runs)
SUMMARY_KEYS = ("auc_adds", "rep_recall_5px", "ar", "add_mean", "n", "n_invalid")
SUMMARY_LABELS = ["ADD(-S)@0.1d", "AUC of ADD-S", "REP@5px", "AR (MSSD, MSPD)", "mean ADD (mm)", "no pose / n"]


def _summary_cells(r: dict[str, Any]) -> list[str]:
    pct = lambda v: "–" if v is None else f"{v:.1f}"  # noqa: E731
    mm = "–" if r.get("add_mean") is None or r["add_mean"] != r["add_mean"] else f"{1000.0 * r['add_mean']:.0f}"
    inv = "–" if r.get("n") is None else f"{r.get('n_invalid') or 0} / {r['n']}"
    return [pct(r["mean"]), pct(r.get("auc_adds")), pct(r.get("rep_recall_5px")), pct(r.get("ar")), mm, inv]


def _summary_lines(t: dict[str, Any]) -> list[str]:
    head = ["2D-3D extractor", "PnP type"] + SUMMARY_LABELS
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    last = None
    for r in t["rows"]:
        ext = EXTRACTOR_LABELS.get(r["extractor"], r["extractor"]) if r["extractor"] != last else ""
        last = r["extractor"]
        lines.append("| " + " | ".join([ext, HEAD_LABELS.get(r["pnp"], r["pnp"])] + _summary_cells(r)) + " |")
    return lines


def _table1_lines(t: dict[str, Any], fmt: str) -> list[str]:
    objs = t["objects"]
    head = ["2D-3D extractor", "PnP type"] + [o + (" (s)" if o in t["symmetric"] else "") for o in objs] + ["Mean"]
    body = []
    last = None
    for r in t["rows"]:
        ext = EXTRACTOR_LABELS.get(r["extractor"], r["extractor"]) if r["extractor"] != last else ""
        last = r["extractor"]
        vals = [f"{r['values'][o]:.1f}" if o in r["values"] else "–" for o in objs] + [f"{r['mean']:.1f}"]
        body.append([ext, HEAD_LABELS.get(r["pnp"], r["pnp"])] + vals)
    if fmt == "md":
        return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(b) + " |" for b in body]
    cols = "|".join("c" for _ in head)
    out = [f"\\begin{{tabular}}{{|{cols}|}}", "\\hline " + " & ".join(head) + " \\\\", "\\hline"]
    for b in body:
        if b[0] and out[-1] != "\\hline":
            out.append("\\hline")
        out.append(" & ".join(x.replace("–", "-") for x in b) + " \\\\")
    return out + ["\\hline", "\\end{tabular}"]


def _paper_table1_lines(fmt: str) -> list[str]:
    t = {"objects": LMO_OBJECTS, "symmetric": ["eggbox", "glue"], "rows": [
        {"extractor": e, "pnp": h, "values": dict(zip(LMO_OBJECTS, v[:8])), "mean": v[8]} for (e, h), v in PAPER_TABLE1.items()]}
    t["rows"].sort(key=lambda r: _cell_key(r["extractor"], r["pnp"]))
    return _table1_lines(t, fmt)


def write_table1(t: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """``table1.md`` (the paper's layout, then each cell's finer measures), ``table1.csv``,
    ``table1_summary.csv`` (those measures; ``add_mean`` in metres) and ``table1.tex`` in ``out_dir``."""
    out = Path(out_dir)
    md, cs, tex, summary = out / "table1.md", out / "table1.csv", out / "table1.tex", out / "table1_summary.csv"
    lmo = t.get("data") == "lmo"
    text = [f"# Table 1: ADD(-S)@0.1d (%) per object, {t.get('data') or 'the sweep'}'s test split", ""] + _table1_lines(t, "md")
    text += ["", "Each cell's mean recalls (%), mean plain ADD of its poses and the instances with no pose:", ""] + _summary_lines(t)
    if lmo:
        text += ["", "The paper's Table 1 (LM-O), for reference:", ""] + _paper_table1_lines("md")
    md.write_text("\n".join(text) + "\n")
    with cs.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["extractor", "pnp"] + t["objects"] + ["mean"])
        for r in t["rows"]:
            w.writerow([r["extractor"], r["pnp"]] + [r["values"].get(o, "") for o in t["objects"]] + [r["mean"]])
    with summary.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["extractor", "pnp", "add_recall_0.1d", *SUMMARY_KEYS])
        for r in t["rows"]:
            w.writerow([r["extractor"], r["pnp"], r["mean"], *(r.get(k) for k in SUMMARY_KEYS)])
    tex_lines = _table1_lines(t, "tex") + (["", "% the paper's Table 1 (LM-O)"] + _paper_table1_lines("tex") if lmo else [])
    tex.write_text("\n".join(tex_lines) + "\n")
    return [md, cs, summary, tex]


def table4_rows(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One row per job: ``extractor_depth``, ``pnp_depth`` (from its ``depth_ablation`` choice,
    else its ``extractor.use_depth`` / ``pnp.use_depth`` overrides, true unless overridden),
    ADD(-S)@0.1d and AUC of ADD-S (%)."""
    rows, data = [], None
    for run in runs:
        ov = _overrides(run)
        conds = run.get("per_condition") or []
        if not conds:
            raise ValueError(f"{run['run_dir']}/metrics.json has no test result (per_condition)")
        data = data or run.get("choices", {}).get("data")
        cell = DEPTH_CELLS.get(run.get("choices", {}).get("depth_ablation"))  # conf/depth_ablation/<cell>.yaml
        ext_d, pnp_d = cell if cell else (_bool(ov.get("extractor.use_depth"), True), _bool(ov.get("pnp.use_depth"), True))
        rows.append({"extractor_depth": ext_d, "pnp_depth": pnp_d,
                     "add": conds[0]["add_recall_0.1d"], "auc_adds": conds[0].get("auc_adds"), "run_dir": run["run_dir"]})
    rows.sort(key=lambda r: (not r["extractor_depth"], not r["pnp_depth"]))
    return {"data": data, "rows": rows}


def write_table4(t: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """``table4.md``, ``table4.csv``, ``table4.tex`` in ``out_dir``."""
    out = Path(out_dir)
    md, cs, tex = out / "table4.md", out / "table4.csv", out / "table4.tex"
    yn = lambda b: "w/" if b else "w/o"  # noqa: E731
    auc = lambda v: "–" if v is None else f"{v:.1f}"  # noqa: E731
    lines = [f"# Table 4: depth ablation, {t.get('data') or 'the sweep'}'s test split", "", "| Corr. extractor depth | DG-PnP depth | ADD(-S) | AUC of ADD-S |", "|---|---|---|---|"]
    lines += [f"| {yn(r['extractor_depth'])} | {yn(r['pnp_depth'])} | {r['add']:.1f} | {auc(r['auc_adds'])} |" for r in t["rows"]]
    texl = ["\\begin{tabular}{|c|c|c|c|}", "\\hline Corr. Extractor & DG-PnP & ADD & AUC of ADD-S \\\\", "\\hline"]
    texl += [f"{yn(r['extractor_depth'])} & {yn(r['pnp_depth'])} & {r['add']:.1f} & {auc(r['auc_adds']).replace('–', '-')} \\\\" for r in t["rows"]]
    texl += ["\\hline", "\\end{tabular}"]
    if t.get("data") == "lmo":
        lines += ["", "The paper's Table 4 (LM-O), for reference:", "", "| Corr. extractor depth | DG-PnP depth | ADD(-S) | AUC of ADD-S |", "|---|---|---|---|"]
        lines += [f"| {yn(e)} | {yn(p)} | {a:.1f} | {u:.1f} |" for (e, p), (a, u) in PAPER_TABLE4.items()]
    md.write_text("\n".join(lines) + "\n")
    with cs.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["extractor_depth", "pnp_depth", "add_recall_0.1d", "auc_adds"])
        for r in t["rows"]:
            w.writerow([r["extractor_depth"], r["pnp_depth"], r["add"], r["auc_adds"]])
    tex.write_text("\n".join(texl) + "\n")
    return [md, cs, tex]
