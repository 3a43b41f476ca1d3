"""Real measured data (``shared/data/``) to ``axis-log/1`` (``servotwin import``: :mod:`twin.import_cli`).

Two sources (the mapping is documented in ``docs/data.md``):

* **EMPS** (``DATA_EMPS.mat``, ``DATA_EMPS_PULSES.mat``): one prismatic axis measured on the
  load (side ``link``): ``pos = qm`` [m], ``pos_ref = qg`` [m], ``effort = gtau * vir`` [N]
  (the drive's force command), ``vel`` [m/s] = central difference of ``qm`` over the
  recorded ``t`` (one-sided at both ends), plus the raw ``vir`` [V] (and ``pulses_N`` in
  the validation file) as extra columns.
* **KUKA KR300 R2500** (``recorded_FF_{A,B,C}_08ms.mat``): one log per axis 1..6 with
  ``pos``/``vel`` = the motor encoder expressed on the link side (deg -> rad, side
  ``link``), ``pos_ref``/``vel_ref`` = ``ref_pos_deg`` / ``ref_vel_simple_deg_per_s``,
  ``effort`` = ``act_torque_abs_nm`` (MOTOR-shaft torque [N m]; link torque = gear_ratio x
  effort), ``q1..q6`` = all six motor-encoder joint angles [rad], and for axes 1..3 the
  secondary link-side encoder as ``pos_link_se`` / ``vel_link_se`` [rad, rad/s].

Nothing is written unless every log of the source converts and validates; the logs are
written into a temporary folder and then moved into place.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from twin.axislog import AxisLog, write_axis_log
from twin.errors import LogFormatError

EMPS_FILES = ("DATA_EMPS.mat", "DATA_EMPS_PULSES.mat")
KUKA_FILES = ("recorded_FF_A_08ms.mat", "recorded_FF_B_08ms.mat", "recorded_FF_C_08ms.mat")
DEG = math.pi / 180.0


def _load_mat(path: Path) -> dict:
    from scipy.io import loadmat

    if not path.is_file():
        raise LogFormatError(f"{path}: source file not found; give the .mat file or its folder "
                             "(e.g. shared/data/emps)")
    try:
        return loadmat(path, squeeze_me=True)
    except Exception as exc:  # scipy raises ValueError, MatReadError, TypeError... on corrupt files
        raise LogFormatError(f"{path}: cannot read as a MATLAB file ({type(exc).__name__}: {exc}); "
                             "the file is corrupt or not a .mat file: fetch it again") from None


def _field(container, name: str, path: Path, what: str) -> np.ndarray:
    try:
        value = container[name]
    except (KeyError, ValueError, IndexError):
        raise LogFormatError(f"{path}: field {what}{name!r} is missing; this is not the expected data set") from None
    if isinstance(value, np.ndarray) and value.dtype == object and value.shape == ():
        value = value.item()
    return np.asarray(value)


def _central_difference(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """dx/dt by central differences over the recorded (non-uniform) t; one-sided at the ends."""
    v = np.empty_like(x)
    v[1:-1] = (x[2:] - x[:-2]) / (t[2:] - t[:-2])
    v[0] = (x[1] - x[0]) / (t[1] - t[0])
    v[-1] = (x[-1] - x[-2]) / (t[-1] - t[-2])
    return v


def emps_log(path: str | os.PathLike) -> AxisLog:
    """Convert one EMPS file (``DATA_EMPS.mat`` or ``DATA_EMPS_PULSES.mat``) to an AxisLog.

    Args:
        path: The .mat file.
    """
    path = Path(path)
    d = _load_mat(path)
    t, qm, qg, vir = (_field(d, k, path, "").astype(np.float64).ravel() for k in ("t", "qm", "qg", "vir"))
    gtau, kp, kv = (float(_field(d, k, path, "")) for k in ("gtau", "kp", "kv"))
    if not (t.size == qm.size == qg.size == vir.size) or t.size < 3:
        raise LogFormatError(f"{path}: t, qm, qg, vir have sizes {t.size}, {qm.size}, {qg.size}, {vir.size}; "
                             "they must be equal (>= 3 samples): the file is damaged")
    columns = {"pos": qm, "vel": _central_difference(t, qm), "pos_ref": qg, "effort": gtau * vir, "vir": vir}
    if "pulses_N" in d:
        columns["pulses_N"] = _field(d, "pulses_N", path, "").astype(np.float64).ravel()
    meta = {
        "format": "axis-log/1", "joint_type": "prismatic", "side": "link", "axis": 1,
        "source": f"EMPS benchmark (Janot, Gautier, Brunot 2019), {path.name}",
        "notes": ("pos = qm [m]; pos_ref = qg [m]; effort = gtau*vir [N] (force command); "
                  "vel = central difference of qm over t [m/s]; vir [V] kept as column"
                  + ("; pulses_N kept as column (force pulses already inside vir)" if "pulses_N" in columns else "")),
        "emps": {"gtau": gtau, "kp": kp, "kv": kv},
    }
    return AxisLog.from_arrays(t, columns, meta)


def kuka_logs(path: str | os.PathLike) -> list[AxisLog]:
    """Convert one KUKA KR300 recording to six AxisLogs (axes 1..6).

    Args:
        path: A ``recorded_FF_*_08ms.mat`` file.
    """
    path = Path(path)
    d = _load_mat(path)
    rec = _field(d, "rec", path, "")
    para = d.get("para")
    if rec.dtype.names is None:
        raise LogFormatError(f"{path}: 'rec' is not a struct; this is not the KUKA KR300 recording")

    def r(name):
        return _field(rec, name, path, "rec.").astype(np.float64)

    t = r("time_cont").ravel()
    pos_mot, vel_mot = r("act_pos_mot_deg") * DEG, r("act_vel_mot_deg_per_s") * DEG
    pos_se, vel_se = r("act_pos_se_deg") * DEG, r("act_vel_se_deg_per_s") * DEG
    torque, ref_pos, ref_vel = r("act_torque_abs_nm"), r("ref_pos_deg") * DEG, r("ref_vel_simple_deg_per_s") * DEG
    for name, a in (("act_pos_mot_deg", pos_mot), ("act_vel_mot_deg_per_s", vel_mot),
                    ("act_torque_abs_nm", torque), ("ref_pos_deg", ref_pos), ("act_pos_se_deg", pos_se)):
        if a.shape != (6, t.size):
            raise LogFormatError(f"{path}: rec.{name} has shape {a.shape}; expected (6, {t.size}) (six axes "
                                 "by samples): the file is damaged or another data set")
    para_values = {}
    if para is not None and getattr(para, "dtype", None) is not None and para.dtype.names:
        for key in ("u", "k_T", "J_mr"):
            if key in para.dtype.names:
                para_values[key] = np.asarray(_field(para, key, path, "para."), dtype=np.float64).ravel()
    traj = str(d.get("traj_name", ""))
    logs = []
    for ax in range(6):
        columns = {"pos": pos_mot[ax], "vel": vel_mot[ax], "pos_ref": ref_pos[ax], "vel_ref": ref_vel[ax],
                   "effort": torque[ax], **{f"q{k + 1}": pos_mot[k] for k in range(6)}}
        if ax < 3:
            columns["pos_link_se"] = pos_se[ax]
            columns["vel_link_se"] = vel_se[ax]
        meta = {
            "format": "axis-log/1", "joint_type": "revolute", "side": "link", "axis": ax + 1,
            "source": f"KUKA KR300 R2500 ultra, Weigand et al. 2021 (MIT licence), {path.name}, trajectory {traj}",
            "notes": ("pos/vel = motor encoder expressed on the link side (deg -> rad); effort = act_torque_abs_nm, "
                      "MOTOR-shaft torque [N m] (link torque = gear_ratio * effort); pos_ref/vel_ref = ref_pos_deg/"
                      "ref_vel_simple_deg_per_s; q1..q6 = motor-encoder joint angles [rad]"
                      + ("; pos_link_se/vel_link_se = secondary link-side encoder [rad, rad/s]" if ax < 3 else "")),
            "effort_side": "motor",
        }
        if "u" in para_values:
            meta["gear_ratio"] = float(para_values["u"][ax])
        motor = {}
        if "k_T" in para_values:
            motor["kt"] = float(para_values["k_T"][ax])
        if "J_mr" in para_values:
            motor["J_rotor"] = float(para_values["J_mr"][ax])
        if motor:
            meta["motor"] = motor
        logs.append(AxisLog.from_arrays(t, columns, meta))
    return logs


def _sources(kind: str, src: Path) -> list[Path]:
    names = EMPS_FILES if kind == "emps" else KUKA_FILES
    if src.is_dir():
        found = [src / n for n in names if (src / n).is_file()]
        if not found:
            raise LogFormatError(f"{src}: no {kind} file in this folder; expected one of {', '.join(names)}")
        return found
    return [src]


def convert(kind: str, src: str | os.PathLike) -> dict[str, AxisLog]:
    """All logs of a source, by output name (nothing written).

    Args:
        kind: ``"emps"`` or ``"kuka"``.
        src: A .mat file or the folder holding the data set's files.
    """
    if kind not in ("emps", "kuka"):
        raise LogFormatError(f"unknown source kind {kind!r}; valid: emps, kuka")
    out: dict[str, AxisLog] = {}
    for path in _sources(kind, Path(src)):
        if kind == "emps":
            out[path.stem] = emps_log(path)
        else:
            for log in kuka_logs(path):
                out[f"{path.stem}_axis{log.meta['axis']}"] = log
    return out


def import_logs(kind: str, src: str | os.PathLike, out_dir: str | os.PathLike) -> list[Path]:
    """Convert a source and write its logs into ``out_dir`` (all or nothing).

    Returns:
        The stems written.
    """
    logs = convert(kind, src)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".import-", dir=out))
    except OSError as exc:
        raise LogFormatError(f"{out}: cannot create the output folder ({exc}); check the path") from None
    try:
        for name, log in logs.items():
            write_axis_log(log, tmp / name)
        stems = []
        for name in logs:
            for ext in (".json", ".csv"):
                os.replace(tmp / f"{name}{ext}", out / f"{name}{ext}")
            stems.append(out / name)
        return stems
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
