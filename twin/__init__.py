"""twin: the physics core of servotwin (drive, controllers, arm, effects, logs, store).

Imports nothing from ``tuning`` or ``viewer``. The flat API below is loaded lazily:
``from twin import Plant`` imports only ``twin.plants`` and what it needs. A function named
like its own module (``twin.simulate.simulate``) is not exported flat: after the submodule
is imported, ``twin.simulate`` is the module, so import it from the module.
"""

from twin.lazy import lazy_exports

_EXPORTS = {
    # values and errors
    "MotorParams": "params", "FOPIGains": "params", "PIGains": "params", "CascadeGains": "params",
    "TwinError": "errors", "ParameterError": "errors", "LogFormatError": "errors",
    "StoreError": "errors", "UnstableError": "errors", "DataError": "errors", "ModelFileError": "errors",
    # plants, kernel, simulation, metrics
    "Plant": "plants", "get_plant": "plants", "PLANT_NAMES": "plants", "ER20C_AXIS4": "plants",
    "closed_loop_batch": "kernel", "itae_batch": "kernel", "tracking_cost_batch": "kernel",
    "Response": "response",  # simulate() itself: ``from twin.simulate import simulate``
    "StepMetrics": "metrics", "step_metrics": "metrics",
    # effects, arm
    "EFFECT_NAMES": "effects", "simulate_with_effects": "effects", "effect_torque": "effects",
    "Arm": "arm", "simulate_arm_step": "arm",
    # data
    "AxisLog": "axislog", "read_axis_log": "axislog", "write_axis_log": "axislog",
    "Store": "store",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
