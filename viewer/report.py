"""Self-contained HTML reports of one run: tables, the paper's figures, MuJoCo renders.

A :class:`Report` is a title and a list of :class:`Section` s holding paragraphs,
:class:`Table` s and :class:`Image` s. The builders turn what the other commands wrote
into one:

- :func:`tune_report`: ``servotwin tune --json`` (single run) or ``--table1`` (``table1/1``):
  gains, metrics, step responses re-simulated from the gains (Figures 11-13), PSO
  convergence (Figure 9), Table 1 beside the paper's numbers;
- :func:`match_report`: ``match/1``: parameters with 95 % intervals, train / held-out gap,
  convergence (Figure 7), the log's signals and key frames when the log is readable;
- :func:`diagnose_report`: ``gap-diagnosis/1``: where / which / how far, with the gap by
  regime, position and frequency;
- :func:`demo_report`: ``demo/1`` (``servotwin demo``);
- :func:`run_report`: a stored run (``twin.store``): physical vs twin samples, parameter
  sets, events, key frames with the twin's ghost.

The content model and the HTML writer are :mod:`viewer.report_html` (re-exported here).
:func:`write_report` writes ``index.html`` (images as base64 ``data:`` URIs, inline CSS,
no script, no external URL) into a temporary folder beside ``DIR`` and renames it to
``DIR`` at the end, so a failure leaves no partial folder. Every table cell that prints
a number of the source JSON carries ``data-json`` (its path there, ``a.b.0.c``) so a
reader (and the tests) can check it against the file it came from; ``data-scale`` says
it is printed multiplied (e.g. 100 for a share shown in %). Numbers print with 4
significant digits unless a column says otherwise.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tuning.table1 import PAPER_TABLE1
from twin.errors import DataError, StoreError

from viewer import figures
from viewer.report_html import (MARKER, PAPER_REF, Cell, Image, Report, Section, Table, check_out_dir, out_plan,
                                report_images, to_html, write_pdf, write_report)
from viewer.report_inputs import PARETO_KEY, REQUIRED, validate

TUNE_KEYS = ("gains", "itae", "metrics", "history")
"""Fields of a single tune result (which has no ``format`` field)."""
KEY_FRAMES = 6


# ----------------------------------------------------------------------------- number cells

def fmt(v: Any, digits: int = 4) -> str:
    """A number with ``digits`` significant digits (``-`` for None / non-finite / missing)."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
        return "-"
    return f"{float(v):.{digits}g}"


def num(data: Mapping, path: str, digits: int = 4, scale: float = 1.0) -> Cell:
    """A cell printing the value at ``path`` of ``data`` (times ``scale``)."""
    v = lookup(data, path)
    shown = None if not _is_num(v) else float(v) * scale
    return Cell(fmt(shown, digits), path if _is_num(v) else None, scale)


def text(s: Any) -> Cell:
    """A cell of plain text."""
    return Cell("-" if s is None else str(s))


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def lookup(data: Any, path: str) -> Any:
    """The value at a dotted path (list indices as numbers); None when absent."""
    cur = data
    for part in path.split("."):
        if isinstance(cur, Mapping):
            cur = cur.get(part)
        elif isinstance(cur, (list, tuple)) and part.lstrip("-").isdigit() and -len(cur) <= int(part) < len(cur):
            cur = cur[int(part)]
        else:
            return None
    return cur


def _key(name: str) -> str:
    """A dict key made safe for the dotted path (keys never hold dots in these JSON files)."""
    if "." in name:
        raise DataError(f"key {name!r} holds a '.', which the report's data paths cannot name")
    return name


# ----------------------------------------------------------------------------- inputs

def load_json(path: str | os.PathLike, formats: Sequence[str | None]) -> dict:
    """Read a result JSON and check its ``format`` field.

    Args:
        path: The file.
        formats: Accepted values of ``format`` (None: a single ``servotwin tune`` result,
            which has no format field but has ``gains``, ``itae``, ``metrics``, ``history``).

    Raises:
        DataError: Missing or unreadable file, not JSON, another format (names the
            accepted formats), or a field of the wrong type, not finite or not one of its
            valid values (:func:`viewer.report_inputs.validate`: names the field path).
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: no such file; give the JSON a servotwin command wrote (e.g. --json OUT.json)")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{p}: not valid JSON ({exc}); give the file a servotwin command wrote") from None
    if not isinstance(data, dict):
        raise DataError(f"{p}: the JSON is a {type(data).__name__}, expected an object with a 'format' field")
    fmt_ = data.get("format")
    if fmt_ is None and None in formats and all(k in data for k in TUNE_KEYS):
        fmt_ = None
    elif fmt_ is None or fmt_ not in formats:
        valid = ", ".join(f"'{f}'" for f in formats if f is not None)
        if None in formats:
            valid += " or a single tune result (fields " + ", ".join(TUNE_KEYS) + ")"
        raise DataError(f"{p}: format {fmt_!r} is not what this report reads; valid: {valid}")
    if fmt_ == "tune/1" and data.get("mode") == "pareto":
        fmt_ = PARETO_KEY  # the fronts of ``servotwin tune --pareto``
    missing = [k for k in REQUIRED[fmt_] if k not in data]
    if missing:
        raise DataError(f"{p}: a {fmt_ or 'tune'} result needs the field(s) {', '.join(missing)}; "
                        f"the file is incomplete: write it again with the servotwin command")
    validate(data, fmt_, str(p))  # types, finiteness, enumerations (viewer.report_inputs)
    return data


# ----------------------------------------------------------------------------- renders

def _render_section(title: str, t: np.ndarray, q: np.ndarray | None, q_twin: np.ndarray | None, *,
                    render: bool, frames: int = KEY_FRAMES, payload_kg: float = 0.0, note: str = "") -> Section:
    """Key frames of a motion from the ``overview`` camera (the twin's ghost where given)."""
    if q is None:
        return Section(title, ("No joint angles in this data (no q1..q6, no revolute pos): nothing to render.",))
    if not render:
        return Section(title, ("Renders skipped (--no-render).",))
    from viewer.render import ArmRenderer

    items: list = []
    if note:
        items.append(note)
    with ArmRenderer(payload_kg=payload_kg) as r:
        shots = r.key_frames(t, q, q_twin, frames)
    for f in shots:
        pose = ", ".join(f"{math.degrees(v):.0f}" for v in f.q)
        cap = f"t = {f.t:.3f} s; joints [deg] {pose}"
        if f.ghost and f.q_twin is not None:
            cap += f"; twin (blue ghost) differs by up to {math.degrees(np.max(np.abs(f.q_twin - f.q))):.2f} deg"
        items.append(Image(cap, figures.image_png(f.image), "render"))
    return Section(title, tuple(items))


def _log_section(log_path: str | None, *, render: bool, frames: int = KEY_FRAMES, base: Path | None = None,
                 title: str = "Recorded motion") -> list[Section]:
    """Signals and key frames of the axis log a result refers to (when it can be read).

    A log not found at its recorded path is looked for beside the result JSON (``base``).
    """
    if not log_path:
        return []
    from twin.axislog import read_axis_log
    from twin.errors import LogFormatError

    stem = Path(str(log_path)).with_suffix("") if str(log_path).endswith((".csv", ".json")) else Path(str(log_path))
    if not stem.with_suffix(".csv").is_file() and base is not None and (base / stem.name).with_suffix(".csv").is_file():
        log_path = str(base / stem.name)  # the log moved along with the JSON (relative path from elsewhere)
    try:
        log = read_axis_log(log_path)
    except LogFormatError as exc:
        return [Section(title, (f"The log {log_path} cannot be read now ({exc}); no signals or renders.",))]
    from viewer.render import joint_angles_from_columns

    units = {"pos": "rad", "vel": "rad/s", "vel_ref": "rad/s", "i_q": "A", "i_q_ref": "A", "u_q": "V", "effort": "N m"}
    chans = {c: (log.columns[c], units[c]) for c in ("pos", "vel", "i_q", "effort", "u_q") if c in log.columns}
    sec = Section(title, (f"Axis log {log_path} ({len(log.t)} samples, {log.t[-1] - log.t[0]:.3g} s, side "
                          f"{log.meta.get('side', '?')}).",
                          Image("recorded channels", figures.signals(log.t, chans, title=Path(str(log_path)).name))))
    q = joint_angles_from_columns(log.columns, log.meta, len(log.t))
    return [sec, _render_section("Key frames of the motion (MuJoCo, camera 'overview')", log.t, q, None,
                                 render=render, frames=frames)]


def _base(source: str) -> Path | None:
    """Folder of the result JSON a report is built from (None when not a file)."""
    return Path(source).parent if source and Path(source).is_file() else None


# ----------------------------------------------------------------------------- tune

def _gains_from_dict(g: Mapping[str, float], controller: str | None = None):
    from twin.params import CascadeGains

    kind = controller or ("fopi" if "lambda_i" in g else "pi")
    if kind == "fopi":
        return CascadeGains.from_list([g["kp_i"], g["ki_i"], g.get("lambda_i", 1.0), g["kp_s"], g["ki_s"],
                                       g.get("lambda_s", 1.0)], "fopi")
    return CascadeGains.from_list([g["kp_i"], g["ki_i"], g["kp_s"], g["ki_s"]], "pi")


def _simulate(plant: str, gains, step_rpm: float = 400.0, duration: float = 0.5, dt: float = 1e-4):
    """The step response of ``gains`` on ``plant`` (the kernel; the MuJoCo arm for ``arm``)."""
    if plant == "arm":
        from twin.arm import simulate_arm_step

        return simulate_arm_step(gains, step_rpm=step_rpm, duration=duration)
    from twin.simulate import simulate

    return simulate(plant, gains, step_rpm=step_rpm, duration=duration, dt=dt)


def _gain_units(speed_unit: str) -> dict[str, str]:
    return {"kp_i": "V/A", "ki_i": "V/(A s^lambda)", "lambda_i": "-", "kp_s": f"A/({speed_unit})",
            "ki_s": f"A/({speed_unit} s^lambda)", "lambda_s": "-"}


MARGIN_ROWS = (("gain_margin_db", "gain margin [dB]"), ("phase_margin_deg", "phase margin [deg]"),
               ("gain_crossover_rad_s", "gain crossover [rad/s]"), ("phase_crossover_rad_s", "phase crossover [rad/s]"),
               ("ms", "peak sensitivity Ms"), ("bandwidth_rad_s", "bandwidth -3 dB [rad/s]"),
               ("phase_slope_deg_per_decade", "phase slope at crossover [deg/decade]"))
LOOP_KEYS = (("speed_loop", "speed loop"), ("current_loop", "current loop"))


def _analysis(plant: str, gains, dt: float):
    """``twin.frequency.analyze`` of ``gains`` on the named plant at loop period ``dt`` [s]."""
    from twin.frequency import analyze
    from twin.plants import get_plant

    return analyze(get_plant(plant), gains, dt)


def _margins_items(data: Mapping, plant: str, gains, dt: float, label: str) -> list:
    """Margins of both loops (from the JSON's ``analysis`` when it has one) and the Bode plot of ``gains``."""
    try:
        a = _analysis(plant, gains, dt)
    except Exception as exc:  # a plant or gains that do not analyse here: say so, keep the rest
        return [f"Frequency analysis not computed: {exc}"]
    own = isinstance(data.get("analysis"), Mapping)
    d = data["analysis"] if own else a.as_dict()

    def cell(loop: str, key: str) -> Cell:
        return num(data, f"analysis.{loop}.{key}") if own else text(fmt(d[loop].get(key)))

    rows = [(text("stable"),) + tuple(text("yes" if d[lp].get("stable") else "UNSTABLE") for lp, _ in LOOP_KEYS)]
    rows += [(text(name),) + tuple(cell(lp, key) for lp, _ in LOOP_KEYS) for key, name in MARGIN_ROWS]
    src = "the JSON's analysis" if own else "re-analysed from the gains in the JSON"
    items: list = [Table(f"frequency analysis of {label} ({src}; twin.frequency)",
                         ("quantity",) + tuple(h for _, h in LOOP_KEYS), tuple(rows))]
    items += [f"{h}: {n}" for lp, h in LOOP_KEYS for n in d[lp].get("notes") or ()]
    items.append(Image(f"Bode plots of the open loops of {label}, margins marked (discrete loop at {dt:g} s; "
                       "dashed: closed loop)", figures.bode(a)))
    return items


METRIC_ROWS = (("overshoot_pct", "overshoot [%]"), ("peak_time_s", "peak time [s]"),
               ("rise_time_s", "rise time [s]"), ("settling_time_s", "settling time [s] (2 %)"))


def _pareto_report(data: Mapping, *, source: str) -> Report:
    """Report of ``servotwin tune --pareto``: both fronts, their hypervolumes, where each wins."""
    from tuning.pareto import OBJECTIVES

    block = data["pareto"]
    objs = list(block["objectives"])
    fronts = block["fronts"]
    cmp_ = block.get("comparison") or {}
    hv = cmp_.get("hypervolume") or {}
    cons = block.get("constraints") or {}
    budget = block.get("budget") or {}
    overview = Table("run", ("field", "value"), (
        (text("plant"), text(data.get("plant"))), (text("objectives"), text(", ".join(objs))),
        (text("optimizer"), text(block.get("optimizer"))),
        (text("budget per family"), text(", ".join(f"{k} {v}" for k, v in budget.items()))),
        (text("constraints"), text(", ".join(f"{k} {fmt(v)}" for k, v in cons.items()))),
        (text("inertia factors"), text(block.get("inertia_factors") or "nominal")), (text("seed"), num(data, "seed", 8))))
    fam_rows = []
    for name, fr in fronts.items():
        on = (cmp_.get("union_front") or {}).get(name) or {}
        fam_rows.append((text(name), text(len(fr["points"])), text(fmt(hv.get(name))),
                         text(f"{100 * on['share']:.0f} %" if _is_num(on.get("share")) else "-")))
    families = Table("the fronts (hypervolume at the common reference point; share of the joint front)",
                     ("family", "points", "hypervolume", "on the joint front"), tuple(fam_rows))
    best = []
    for name, fr in fronts.items():
        for o in objs:
            pts = [pt for pt in fr["points"] if _is_num(pt["objectives"].get(o))]
            if not pts:
                continue
            pt = min(pts, key=lambda q: q["objectives"][o])
            best.append((text(name), text(f"best {o}"),) + tuple(text(fmt(pt["objectives"].get(k))) for k in objs)
                        + (text(fmt(pt.get("pm_deg"))), text(fmt(pt.get("gm_db"))), text(fmt(pt.get("ms")))))
    extremes = Table("each front's extreme points", ("family", "point") + tuple(objs) + ("PM [deg]", "GM [dB]", "Ms"),
                     tuple(best))
    fig = Image("Pareto fronts, pairwise projections (each point a gain set meeting the margin constraints)",
                figures.pareto_fronts({name: [[pt["objectives"][o] for o in objs] for pt in fr["points"]]
                                       for name, fr in fronts.items()},
                                      [OBJECTIVES[o][2] if o in OBJECTIVES else o for o in objs]))
    return Report(f"servotwin tune --pareto on {data.get('plant')}", "PI vs FOPI fronts",
                  (Section("Pareto fronts", (overview, families, extremes, fig)),), source)


def _robust_section(robust: Mapping) -> Section:
    """Overshoot, settling and margins over the inertia factors, per gain set (``tune --inertia-range``)."""
    sweep = robust["sweep"]
    factors = list(sweep["factors"])
    labels = [k for k in sweep if k != "factors"]
    rows = []
    for lab in labels:
        m = sweep[lab]
        for i, f in enumerate(factors):
            rows.append((text(lab), text(fmt(f)),) + tuple(text(fmt((m.get(k) or [None] * len(factors))[i]))
                                                            for k in ("overshoot_pct", "settling_time_s", "itae",
                                                                      "pm_deg", "gm_db", "ms")))
    table = Table(f"over J x factors ({robust.get('objective') or 'sweep'})",
                  ("gains", "J factor", "OS [%]", "Ts [s]", "ITAE", "PM [deg]", "GM [dB]", "Ms"), tuple(rows))
    fig = Image("overshoot and settling time over the inertia factor (payload)",
                figures.inertia_sweep(factors, {lab: sweep[lab] for lab in labels}))
    return Section("Robustness over inertia (payload)", (table, fig))


def tune_report(data: Mapping, *, source: str = "") -> Report:
    """Report of a single tuning (``servotwin tune --json``), of Table 1 (``table1/1``) or of
    Pareto fronts (``tune --pareto``)."""
    if data.get("format") == "table1/1":
        return _table1_report(data, source=source)
    if data.get("mode") == "pareto":
        return _pareto_report(data, source=source)
    from twin.plants import get_plant

    plant = str(data.get("plant"))
    ctrl = str(data.get("controller"))
    unit = get_plant(plant).speed_unit if plant else "rad/s"
    overview = Table("run", ("field", "value"), (
        (text("plant"), text(plant)), (text("controller"), text(ctrl)), (text("optimizer"), text(data.get("optimizer"))),
        (text("evaluations"), num(data, "evaluations", 8)), (text("wall time [s]"), num(data, "wall_s")),
        (text("ITAE"), num(data, "itae", 5)), (text("seed"), num(data, "seed", 8)),
        (text("stop"), text(data.get("message")))))
    gu = _gain_units(unit)
    gains = Table("tuned gains", ("gain", "value", "unit"),
                  tuple((text(k), num(data, f"gains.{_key(k)}", 6), text(gu.get(k, ""))) for k in data["gains"]))
    arm = data.get("arm_verification") or {}
    arm_m = arm.get("metrics") or {}
    metrics = Table("step metrics: the twin's plant and the MuJoCo arm (axis 4)", ("metric", f"twin ({plant})", "arm"),
                    tuple((text(label), num(data, f"metrics.{k}"),
                           num(data, f"arm_verification.metrics.{k}") if k in arm_m else text("-"))
                          for k, label in METRIC_ROWS))
    items: list = [overview, gains, metrics]
    if arm.get("note"):
        items.append(f"Arm check: {arm['note']}.")
    sections = [Section("Tuning result", tuple(items))]
    figs: list = []
    try:
        step = float(data.get("step_rpm") or 400.0)  # tune/1 records its step, horizon and loop period
        duration, dt = float(data.get("duration") or 0.5), float(data.get("dt") or 1e-4)
        resp = _simulate(plant, _gains_from_dict(data["gains"], ctrl), step, duration, dt)
        want = (data.get("metrics") or {}).get("overshoot_pct")
        got = resp.metrics(0.02).overshoot_pct
        if _is_num(want) and abs(got - want) > 0.1:
            figs.append(f"Note: the re-simulated {step:g} rpm / {duration:g} s step has {got:.2f} % overshoot, the "
                        f"JSON {want:.2f} %: the run used another step, horizon or loop period.")
        figs.append(Image(f"{step:g} rpm speed step with the tuned gains (re-simulated from the gains in the JSON)",
                          figures.step_responses([(f"opt-{ctrl.upper()}", resp.t, resp.signals["speed"])],
                                                 (resp.t, resp.signals["speed_ref"]), title=f"step response on {plant}",
                                                 unit=resp.units["speed"])))
    except Exception as exc:  # a plant or gains that do not simulate here: say so, keep the rest
        figs.append(f"Step response not re-simulated: {exc}")
    figs.append(Image("PSO convergence: best cost per iteration (like the paper's Figure 9)",
                      figures.convergence({f"{ctrl} ({data.get('optimizer')})": data["history"]},
                                          title="convergence", ylabel="best cost (ITAE)")))
    sections.append(Section("Figures", tuple(figs)))
    dt = float(data.get("dt") or 1e-4)
    sections.append(Section("Frequency response and margins",
                            tuple(_margins_items(data, plant, _gains_from_dict(data["gains"], ctrl), dt,
                                                 f"the tuned {ctrl} gains"))))
    if data.get("robust"):
        sections.append(_robust_section(data["robust"]))
    return Report(f"servotwin tune: {ctrl} on {plant}", f"{data.get('optimizer')}, {data.get('evaluations')} evaluations",
                  tuple(sections), source)


def _table1_margins(rows: Sequence[Mapping], plant: str) -> Section:
    """Margins of every Table 1 row on ``plant`` and the Bode plots of the optimized rows (re-analysed)."""
    cols = (("speed_loop", "phase_margin_deg", "speed PM [deg]"), ("speed_loop", "gain_margin_db", "speed GM [dB]"),
            ("speed_loop", "ms", "speed Ms"), ("speed_loop", "gain_crossover_rad_s", "speed crossover [rad/s]"),
            ("speed_loop", "phase_slope_deg_per_decade", "speed phase slope [deg/dec]"),
            ("current_loop", "phase_margin_deg", "current PM [deg]"),
            ("current_loop", "gain_margin_db", "current GM [dB]"))
    trows, figs = [], []
    for r in rows:
        if r["plant"] != plant:
            continue
        try:
            an = _analysis(plant, _gains_from_dict(r["gains"], r.get("controller")), 1e-4)
            a = an.as_dict()
        except Exception as exc:
            figs.append(f"{r['row']}: not analysed ({exc})")
            continue
        trows.append((text(r["row"]),) + tuple(text(fmt(a[lp][k]) if a[lp]["stable"] else "unstable")
                                               for lp, k, _ in cols))
        if r["row"].startswith("opt-") and "ITAE only" not in r["row"]:
            figs.append(Image(f"Bode plots of the open loops of {r['row']} on {plant}, margins marked (dashed: "
                              "closed loop)", figures.bode(an)))
    table = Table(f"margins of the Table 1 rows on {plant} (re-analysed from the gains; twin.frequency, 10 kHz)",
                  ("row",) + tuple(h for _, _, h in cols), tuple(trows))
    return Section(f"Frequency response and margins, plant {plant}", tuple([table] + figs))


def _table1_report(data: Mapping, *, source: str) -> Report:
    rows = data["rows"]
    plants = list(dict.fromkeys(r["plant"] for r in rows))
    paper_rows = (data.get("paper") or {}).get("rows") or {}
    sections = []
    keys = (("overshoot_pct", "OS [%]"), ("peak_time_s", "Tp [s]"), ("settling_time_s", "Ts [s]"))
    for plant in plants:
        header = ["row"]
        for _, h in keys:
            header += [f"{h} twin", f"{h} paper"]
        header += ["ITAE", "evaluations"]
        trows = []
        for i, r in enumerate(rows):
            if r["plant"] != plant:
                continue
            cells = [text(r["row"])]
            for k, _ in keys:
                cells += [num(data, f"rows.{i}.metrics.{k}"),
                          num(data, f"rows.{i}.paper.{k}") if r.get("paper") else text("-")]
            cells += [num(data, f"rows.{i}.itae"), num(data, f"rows.{i}.evaluations", 8)]
            trows.append(tuple(cells))
        imp = Table(f"improvement init-IOPI -> opt-FOPI on {plant}",
                    ("metric", "twin [%]", "paper [%]"),
                    tuple((text(label), num(data, f"improvement_pct.{plant}.{k}", 3),
                           num(data, f"paper.improvement_pct.{k}", 3)) for k, label in keys))
        checks = data.get("checks", {}).get(plant, {})
        items: list = [Table(f"Table 1 on plant {plant}: the twin beside the paper", tuple(header), tuple(trows)), imp]
        if checks:
            items.append("opt-FOPI beats opt-IOPI on all three metrics: "
                         f"{fmt(checks.get('fopi_beats_pi_all_metrics'))}; on ITAE: {fmt(checks.get('fopi_beats_pi_itae'))}.")
        figs, curves, ref, unit, worst = [], [], None, "rpm", 0.0
        for i, r in enumerate(rows):
            if r["plant"] != plant or r["row"] not in figures.COLORS or "ITAE only" in r["row"]:
                continue
            try:
                resp = _simulate(plant, _gains_from_dict(r["gains"], r.get("controller")))
            except Exception as exc:
                figs.append(f"{r['row']}: not re-simulated ({exc})")
                continue
            curves.append((r["row"], resp.t, resp.signals["speed"]))
            ref, unit = (resp.t, resp.signals["speed_ref"]), resp.units["speed"]
            m = resp.metrics(0.02)
            want = r["metrics"].get("overshoot_pct")
            if _is_num(want):
                worst = max(worst, abs(m.overshoot_pct - want))
        if curves:
            figs.insert(0, Image(f"400 rpm step on {plant}: init-IOPI, opt-IOPI, opt-FOPI (like the paper's Figures "
                                 f"11-13); re-simulated from the gains in the JSON (overshoot agrees with the table "
                                 f"within {max(worst, 0.01):.2g} percentage points)",
                                 figures.step_responses(curves, ref, title=f"plant {plant}", unit=unit)))
        table_m = {r["row"]: r["metrics"] for r in rows if r["plant"] == plant and r["row"] in paper_rows}
        figs.append(Image(f"Table 1 on {plant} as bars: twin (colour) vs the paper (grey, hatched)",
                          figures.metrics_vs_paper(table_m, paper_rows, title=f"Table 1, plant {plant}")))
        hist = {r["row"]: r["history"] for r in rows if r["plant"] == plant and r.get("history")}
        if hist and data.get("selection"):   # rows picked from NSGA-II fronts (issue 17)
            figs.append(Image(f"NSGA-II convergence on {plant}: per generation, the best score of the selection "
                              "rule (max over the 3 metrics of metric / init-IOPI) in the feasible population",
                              figures.convergence(hist, title=f"convergence, plant {plant}",
                                                  ylabel="best score (max metric / init-IOPI)")))
        elif hist:
            figs.append(Image(f"PSO convergence on {plant} (like the paper's Figure 9)",
                              figures.convergence(hist, title=f"convergence, plant {plant}", ylabel="best cost (ITAE)")))
        sections.append(Section(f"Plant {plant}", tuple(items + figs)))
        sections.append(_table1_margins(rows, plant))
    fit = data.get("init_fit") or {}
    budget = data.get("budget") or {}
    info = Table("how the rows were made", ("field", "value"), (
        (text("particles"), num(data, "budget.particles", 8)), (text("iterations"), num(data, "budget.iterations", 8)),
        (text("seed"), num(data, "budget.seed", 8)), (text("init-IOPI fit cost"), num(data, "init_fit.cost")),
        (text("trust-region factor"), num(data, "scope.factor"))))
    sections.append(Section("Method", (info, f"init-IOPI gains: {fit.get('method', '-')}.",
                                       f"Paper: {PAPER_REF}; Table 1 rows init-IOPI 13.8 % / 0.157 s / 0.337 s, "
                                       f"opt-IOPI 12.3 % / 0.131 s / 0.301 s, opt-FOPI 8.0 % / 0.108 s / 0.229 s.")))
    return Report("servotwin tune --table1: the paper's Table 1 on the twin",
                  f"PSO {budget.get('particles')} particles x {budget.get('iterations')} iterations, "
                  f"seed {budget.get('seed')}", tuple(sections), source)


# ----------------------------------------------------------------------------- match

def match_report(data: Mapping, *, source: str = "", render: bool = True, frames: int = KEY_FRAMES) -> Report:
    """Report of ``servotwin match --json`` (``match/1``)."""
    units = data.get("units") or {}
    rows = []
    for k in data["params"]:
        k = _key(k)
        ci = (data.get("ci95") or {}).get(k)
        rows.append((text(k), num(data, f"params.{k}", 5),
                     num(data, f"ci95.{k}.0", 5) if ci else text("not identified"),
                     num(data, f"ci95.{k}.1", 5) if ci else text("-"),
                     num(data, f"nominal.{k}", 5), text(units.get(k, "")),
                     text((data.get("methods") or {}).get(k, data.get("method") or ""))))
    params = Table("matched parameters with 95 % intervals", ("parameter", "value", "95 % lo", "95 % hi", "nominal",
                                                               "unit", "method"), tuple(rows))
    gap = Table(f"gap on channel {data.get('channel')}", ("data", "rms", "nrmse"), (
        (text("training"), num(data, "train.rms"), num(data, "train.nrmse")),
        (text("held-out"), num(data, "validation.rms"), num(data, "validation.nrmse"))))
    run = Table("run", ("field", "value"), ((text("method"), text(data.get("method"))),
                                            (text("log"), text(data.get("log"))),
                                            (text("wall time [s]"), num(data, "wall_s"))))
    notes = tuple(f"Note: {n}" for n in data.get("notes") or ())
    figs = (Image("matched parameters: 95 % intervals (bars) and the nominal start (x), relative to the value",
                  figures.params_with_intervals(data["params"], data.get("ci95") or {}, data.get("nominal") or {})),
            Image("PSO convergence of the matching cost (like the paper's Figure 7)",
                  figures.convergence({"matching": data.get("history") or []}, title="behavioral matching",
                                      ylabel="best cost")))
    sections = [Section("Matched parameters", (run, params, gap) + notes), Section("Figures", figs)]
    sections += _log_section(data.get("log"), render=render, frames=frames, base=_base(source))
    return Report("servotwin match: behavioral matching", f"{data.get('method')} on {data.get('log')}",
                  tuple(sections), source)


# ----------------------------------------------------------------------------- diagnose

def diagnose_report(data: Mapping, *, source: str = "", render: bool = True, frames: int = KEY_FRAMES) -> Report:
    """Report of ``servotwin diagnose --json`` (``gap-diagnosis/1``): where, which, how far."""
    unit = data.get("unit", "")
    sel = " + ".join(data.get("selected") or []) or "none (nothing significant beyond noise)"
    summary = Table("answer (held-out data)", ("quantity", "value"), (
        (text(f"baseline gap rms [{unit}]"), num(data, "baseline.rms")),
        (text("baseline nrmse [%]"), num(data, "baseline.nrmse", 3, 100.0)),
        (text(f"final gap rms [{unit}]"), num(data, "final.rms")),
        (text("final nrmse [%]"), num(data, "final.nrmse", 3, 100.0)),
        (text("gap removed [%]"), num(data, "final.reduction", 3, 100.0)),
        (text("selected effects"), text(sel))))
    intro = (f"Log {data.get('log')}; channel {data.get('channel')} [{unit}]. Held-out data: {data.get('validation')}.")
    where = Table("WHERE: the held-out gap by operating regime", ("regime", "time share [%]", "gap share [%]",
                                                                 f"rms before [{unit}]", f"rms after [{unit}]",
                                                                 "reduction [%]"),
                  tuple((text(w["regime"]), num(data, f"where.{i}.time_share", 3, 100.0),
                         num(data, f"where.{i}.gap_share", 3, 100.0), num(data, f"where.{i}.rms_before"),
                         num(data, f"where.{i}.rms_after"), num(data, f"where.{i}.reduction", 3, 100.0))
                        for i, w in enumerate(data.get("where") or [])))
    which = Table("WHICH: each effect alone on the matched twin (best first)",
                  ("effect", "reduction [%]", f"rms after [{unit}]", "significant", "p-value", "parameters"),
                  tuple((text(c["effect"]), num(data, f"candidates.{i}.reduction", 3, 100.0),
                         num(data, f"candidates.{i}.rms_after"), text(fmt(c.get("significant"))),
                         num(data, f"candidates.{i}.p_value", 3),
                         text(", ".join(f"{k} = {fmt(v)}" for k, v in (c.get("params") or {}).items())
                              + (f" ({c['reason']})" if c.get("reason") else "")))
                        for i, c in enumerate(data.get("candidates") or [])))
    rounds = []
    for i, r in enumerate(data.get("rounds") or []):
        tried = ", ".join(f"{t['effect']} {fmt(None if t.get('reduction') is None else 100 * t['reduction'], 3)} %"
                          + ("*" if t.get("significant") else "") for t in r.get("tried") or [])
        rounds.append((num(data, f"rounds.{i}.rms_before"), text(" + ".join(r.get("on_top_of") or []) or "(matched twin)"),
                       text(tried)))
    how = Table("HOW FAR: forward selection, round by round (* significant)",
                (f"rms before [{unit}]", "on top of", "tried: reduction"), tuple(rounds))
    fin = (data.get("final") or {}).get("params") or {}
    fparams = Table("parameters of the selected effects (refitted together)", ("effect", "parameter", "value"),
                    tuple((text(e), text(k), num(data, f"final.params.{_key(e)}.{_key(k)}"))
                          for e, ps in fin.items() for k in ps))
    items: list = [intro, summary, where, which, how]
    if fin:
        items.append(fparams)
    items += [f"Note: {n}" for n in data.get("notes") or ()]
    figs = [Image("where: time share vs gap share, and the gap before / after per regime",
                  figures.gap_by_regime(data.get("where") or []))]
    if data.get("by_position"):
        figs.append(Image("held-out gap by position", figures.gap_by_position(data["by_position"], unit)))
    if (data.get("by_frequency") or {}).get("bands"):
        figs.append(Image("held-out gap power by frequency band", figures.gap_by_frequency(
            data["by_frequency"], data.get("by_frequency_after"))))
    if data.get("candidates"):
        figs.append(Image("which: reduction of each candidate alone", figures.candidate_reductions(data["candidates"])))
    sections = [Section("Gap diagnosis", tuple(items)), Section("Residual figures", tuple(figs))]
    sections += _log_section(data.get("log"), render=render, frames=frames, base=_base(source))
    return Report("servotwin diagnose: the sim-to-real gap", f"selected: {sel}", tuple(sections), source)


# ----------------------------------------------------------------------------- store run

def _twin_joint_angles(t, cols, t_twin, cols_twin, meta, q):
    """The twin's joint angles: the physical pose with the logged axis moved by the integrated speed gap."""
    if q is None or len(t_twin) < 2 or "vel" not in cols_twin or "vel" not in cols:
        return None
    axis = int(meta.get("axis", 4))
    gear = float(meta.get("gear_ratio") or 1.0) if meta.get("side", "motor") == "motor" else 1.0
    v_twin = np.interp(t, t_twin, cols_twin["vel"], left=np.nan, right=np.nan)
    dv = np.nan_to_num(v_twin - np.asarray(cols["vel"], dtype=float))
    dq = np.concatenate([[0.0], np.cumsum(0.5 * (dv[1:] + dv[:-1]) * np.diff(t))]) / gear
    qt = q.copy()
    qt[:, axis - 1] = q[:, axis - 1] + dq
    return qt


def run_report(store, run_id: int | str, *, render: bool = True, frames: int = KEY_FRAMES) -> Report:
    """Report of a stored run: samples (physical vs twin), parameter sets, events, key frames."""
    from viewer.render import joint_angles_from_columns

    runs = store.runs()
    chosen = [r for r in runs if str(r["id"]) == str(run_id)]
    if not chosen:
        recent = ", ".join(f"{r['id']} ({r['name']})" for r in runs[-10:]) or "none"
        raise StoreError(f"no run with id {run_id} in the store at {store.url}; stored runs (newest 10): {recent}")
    run = chosen[0]
    rid = int(run["id"])
    meta = dict(run.get("meta") or {})
    t, cols = store.read_samples(rid, "physical")
    t_twin, cols_twin = store.read_samples(rid, "twin")
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    info = Table("run", ("field", "value"), (  # from the store, not a JSON file: no data-json paths
        (text("id"), text(rid)), (text("name"), text(run["name"])), (text("kind"), text(run["kind"])),
        (text("created (UTC)"), text(time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(run["created"])))),
        (text("provenance"), text(run.get("provenance"))), (text("physical samples"), text(len(t))),
        (text("twin samples"), text(len(t_twin))), (text("time span [s]"), text(fmt(span)))))
    sections = [Section("Stored run", (info,))]
    if len(t) > 1:
        units = {"vel": "rad/s", "vel_ref": "rad/s", "i_q": "A", "u_q": "V", "effort": "N m", "pos": "rad"}
        chans = {c: (cols[c], units[c]) for c in ("vel", "i_q", "u_q", "effort") if c in cols}
        twin = {c: np.interp(t, t_twin, cols_twin[c], left=np.nan, right=np.nan) for c in chans if c in cols_twin} \
            if len(t_twin) > 1 else None
        sections.append(Section("Samples", (Image("physical (black) and twin (blue, dashed) samples",
                                                  figures.signals(t, chans, twin=twin, title=f"run {rid}")),)))
    prows = []
    for kind in ("drive", "gains"):
        for p in store.params_history(kind, rid):
            vals = ", ".join(f"{k} = {fmt(v)}" for k, v in (p.get("values") or {}).items())
            prows.append((text(p["id"]), text(kind), text(p.get("produced_by")), text(vals)))
    if prows:
        sections.append(Section("Parameter sets", (Table("parameter sets of the run", ("id", "kind", "produced by",
                                                                                        "values"), tuple(prows)),)))
    events = store.events(rid)
    if events:
        counts: dict[str, int] = {}
        for e in events:
            counts[e["kind"]] = counts.get(e["kind"], 0) + 1
        t0 = events[0]["time"]
        last = tuple((text(f"{e['time'] - t0:.3f}"), text(e["kind"]), text(json.dumps(e.get("payload") or {})[:160]))
                     for e in events[-30:])
        sections.append(Section("Events", (
            Table("events by kind", ("kind", "count"), tuple((text(k), text(v)) for k, v in counts.items())),
            Table("last 30 events", ("t - first event [s]", "kind", "payload"), last))))
    if len(t):
        q = joint_angles_from_columns(cols, meta, len(t))
        qt = _twin_joint_angles(t, cols, t_twin, cols_twin, meta, q)
        note = ("The twin (translucent blue) is drawn over the physical arm: its axis "
                f"{meta.get('axis', 4)} is the physical angle plus the integrated twin-minus-physical speed."
                if qt is not None else "")
        sections.append(_render_section("Key frames (MuJoCo, camera 'overview')", t, q, qt, render=render,
                                        frames=frames, note=note))
    return Report(f"servotwin run {rid}: {run['name']}", f"{run['kind']} run in {store.url}", tuple(sections),
                  f"{store.url} run {rid}")


# ----------------------------------------------------------------------------- demo

def _store_run_frames(url: str | None, run_id, *, render: bool, frames: int) -> list[Section]:
    """Key frames (with the twin's ghost) of a run in the store at ``url``, when it is there."""
    if not url or run_id is None:
        return []
    from twin.errors import StoreError
    from twin.store import Store

    try:
        store = Store(url, create=False)
    except StoreError as exc:
        return [Section("Key frames", (f"The demo's store cannot be read ({exc}); no renders.",))]
    with store:
        rep = run_report(store, run_id, render=render, frames=frames)
    return [sec for sec in rep.sections if sec.title.startswith(("Samples", "Key frames"))]


def demo_report(data: Mapping, *, source: str = "", render: bool = True, frames: int = KEY_FRAMES) -> Report:
    """Report of ``servotwin demo --json`` (``demo/1``, :func:`tuning.demo.demo_json`).

    Table 1 from the stand-in's measured steps beside the paper's simulated one, the
    steps themselves (machine and twin), matched parameters before / after the payload
    change, convergence of matching and tuning, per-cycle gap, the event timeline, and
    key frames of the stored run with the twin's ghost.
    """
    prog, pay = data.get("program") or {}, data.get("payload") or {}
    summary = Table("demo run", ("field", "value"), (
        (text("run"), text(f"{data.get('run_name')} (id {data.get('run_id')})")), (text("store"), text(data.get("db_url"))),
        (text("axis-4 log"), text(data.get("axis_log"))), (text("wall time [s]"), num(data, "wall_s", 3)),
        (text("speed step [rpm]"), num(data, "program.step_rpm")), (text("cycle [s]"), num(data, "program.cycle_s")),
        (text("payload before [kg]"), num(data, "payload.kg_before")),
        (text("payload after [kg]"), num(data, "payload.kg_after")),
        (text("payload change at [s]"), num(data, "payload.t_change_s")), (text("payload cycle"), num(data, "payload.cycle"))))
    rows = (data.get("table") or {}).get("rows") or []
    keys = (("overshoot_pct", "OS [%]"), ("peak_time_s", "Tp [s]"), ("settling_time_s", "Ts [s]"))
    header = ["row", "cycle"]
    for _, h in keys:
        header += [f"{h} stand-in", f"{h} paper"]
    header += ["rise [s]", "ITAE measured", "note"]
    trows = []
    for i, r in enumerate(rows):
        paper = PAPER_TABLE1.get(r.get("name"), {})
        cells = [text(r.get("name")), num(data, f"table.rows.{i}.cycle", 6)]
        for k, _ in keys:
            cells += [num(data, f"table.rows.{i}.{k}"), Cell(fmt(paper.get(k)))]
        cells += [num(data, f"table.rows.{i}.rise_time_s"), num(data, f"table.rows.{i}.itae"), text(r.get("note") or "")]
        trows.append(tuple(cells))
    table1 = Table(f"Table 1 from the stand-in's measured +{fmt(prog.get('step_rpm'))} rpm steps (2 % band), beside "
                   "the paper's simulated Table 1", tuple(header), tuple(trows))
    items: list = [summary, table1]
    matched = data.get("matched") or {}
    names = list(dict.fromkeys(k for key in ("before_payload", "after_payload")
                               for k in ((matched.get(key) or {}).get("params") or {})))
    if names:
        mrows = []
        for k in names:
            row = [text(k)]
            for key in ("before_payload", "after_payload"):
                base = f"matched.{key}"
                row += [num(data, f"{base}.params.{_key(k)}"), num(data, f"{base}.ci95.{k}.0", 3),
                        num(data, f"{base}.ci95.{k}.1", 3)]
            mrows.append(tuple(row))
        items.append(Table("matched drive parameters before / after the payload change (95 % intervals)",
                           ("parameter", "before", "lo", "hi", "after", "lo", "hi"), tuple(mrows)))
    cyc = tuple((num(data, f"cycles.{i}.cycle", 6), text((c.get("gains") or {}).get("kind")),
                 num(data, f"cycles.{i}.gap"), num(data, f"cycles.{i}.gap_i_q"), num(data, f"cycles.{i}.itae"),
                 num(data, f"cycles.{i}.metrics.overshoot_pct"), num(data, f"cycles.{i}.metrics.settling_time_s"))
                for i, c in enumerate(data.get("cycles") or []))
    if cyc:
        items.append(Table("per cycle: gap between twin and machine, measured step", (
            "cycle", "controller", "gap (speed)", "gap i_q [A]", "ITAE", "OS [%]", "Ts [s]"), cyc))
    sections = [Section("Demo results", tuple(items))]
    figs: list = []
    steps = [(r["name"], r["step"]) for r in rows if r.get("available") and r.get("step")]
    if steps:
        figs.append(Image("measured +400 rpm steps on the stand-in (solid) and the twin in lockstep (dashed), like the "
                          "paper's Figures 11-13", figures.measured_steps(steps)))
    hist = {f"match, cycle {m.get('cycle')}": m.get("history") or [] for m in matched.get("all") or []}
    if hist:
        figs.append(Image("PSO convergence of behavioral matching (like the paper's Figure 7)",
                          figures.convergence(hist, title="matching", ylabel="best cost")))
    thist = {f"{t.get('kind')}, cycle {t.get('cycle')}": t.get("history") or [] for t in data.get("tuning") or []}
    if thist:
        figs.append(Image("PSO convergence of controller tuning on the matched twin (like the paper's Figure 9)",
                          figures.convergence(thist, title="tuning", ylabel="best cost (ITAE)")))
    if figs:
        sections.append(Section("Figures", tuple(figs)))
    timeline = [e for e in data.get("timeline") or [] if e.get("kind") not in ("gap", "cycle_end")]
    if timeline:
        sections.append(Section("Timeline", (Table("events (wall time from the stand-in's start)",
                                                   ("t [s]", "event", "payload"), tuple(
            (num(data, f"timeline.{i}.t_s", 4), text(e["kind"]), text(json.dumps(e.get("payload") or {})[:140]))
            for i, e in enumerate(data["timeline"]) if e in timeline)),)))
    frames_secs = _store_run_frames(data.get("db_url"), data.get("run_id"), render=render, frames=frames)
    if frames_secs:
        sections += frames_secs
    elif isinstance(data.get("axis_log"), str):
        sections += _log_section(data["axis_log"], render=render, frames=frames, base=_base(source))
    return Report("servotwin demo: the twin end to end", f"{data.get('run_name')}: match, tune, update, verify; "
                  f"payload {fmt(pay.get('kg_before'))} -> {fmt(pay.get('kg_after'))} kg", tuple(sections), source)


__all__ = ["Report", "Section", "Table", "Image", "Cell", "fmt", "num", "lookup", "load_json", "tune_report",
           "match_report", "diagnose_report", "demo_report", "run_report", "to_html", "write_report", "write_pdf",
           "report_images", "check_out_dir", "out_plan", "MARKER"]
