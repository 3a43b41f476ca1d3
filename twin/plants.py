"""The named plants the twin simulates (``get_plant``), in the kernel's coefficient form.

Each is a :class:`~twin.plant_model.Plant`: the paper's equations (1)-(2) in eight
coefficients (the layout and the units are in :mod:`twin.plant_model`).

Named plants (``get_plant``): ``paper`` (Fcn1 = 250/(s+150), Fcn2 = 2563.72/(s+2.06)),
``paper-matched`` (Fcn1 = 100/(s+97.16), Fcn2 = 2436.87/(s+1)), ``er20c-axis4``
(:data:`ER20C_AXIS4`, SI) and ``arm`` (the MuJoCo arm; lives in ``twin.arm``).

:class:`Plant` is :mod:`twin.plant_model`, :data:`ER20C_AXIS4` :mod:`twin.axis4` (both
re-exported here); ``twin.arm`` builds on them, so this catalogue can name the arm too.
"""

from __future__ import annotations

from twin.axis4 import ER20C_AXIS4
from twin.errors import ParameterError
from twin.plant_model import SPEED_UNITS, Plant


def _paper(name: str, k1: float, p1: float, k2: float, p2: float) -> Plant:
    return Plant(name=name, a_e=p1, b_e=k1, c_emf=0.0, a_m=p2, b_m=k2, g_load=k2,
                 speed_unit="rpm")


PLANT_NAMES = ("paper", "paper-matched", "er20c-axis4", "arm")


def get_plant(name: str) -> Plant:
    """A named plant (see module docstring).

    Args:
        name: One of :data:`PLANT_NAMES`.

    Raises:
        ParameterError: unknown name (lists the valid ones), or ``arm`` while
            ``twin.arm`` does not provide it.

    ``arm`` returns ``twin.arm.ArmPlant`` (a Plant whose coefficients are the rigid
    reduction of axis 4 at its pose; its own ``simulate`` runs MuJoCo).
    """
    if name == "paper":
        return _paper("paper", 250.0, 150.0, 2563.72, 2.06)
    if name == "paper-matched":
        return _paper("paper-matched", 100.0, 97.16, 2436.87, 1.0)
    if name == "er20c-axis4":
        return Plant.from_motor(ER20C_AXIS4, name="er20c-axis4")
    if name == "arm":
        try:
            from twin import arm  # noqa: PLC0415
        except ImportError:
            arm = None
        if arm is not None and hasattr(arm, "get_plant"):
            return arm.get_plant()
        raise ParameterError("plant 'arm' is the MuJoCo arm: use twin.arm (it is not a "
                             "coefficient-form plant); valid coefficient plants: paper, "
                             "paper-matched, er20c-axis4")
    raise ParameterError(f"unknown plant {name!r}; valid plants: {', '.join(PLANT_NAMES)}")


__all__ = ["Plant", "PLANT_NAMES", "SPEED_UNITS", "ER20C_AXIS4", "get_plant"]
