"""Docking control library: PID, the paper's thrust mixer, the cascaded controller.

No rospy here: time is passed in, so plain pytest covers every module, and
controller_node is thin glue around :class:`CascadeController`.
"""

from __future__ import annotations

from usv_docking.control.cascade import (
    CONTROLLER_PARAMS,
    NODE_PARAMS,
    BodyTwist,
    CascadeController,
    ControlInputs,
    ControllerConfig,
    ControlOutput,
    Fault,
    GateResult,
    ManualCommand,
    Mode,
    StampedGoal,
    safety_gate,
)
from usv_docking.control.mixer import (
    SATURATION_POLICIES,
    Mixer,
    MixerConfig,
    MixerOutput,
    ThrustPair,
    effort_to_pwm,
    pwm_to_effort,
    saturate_efforts,
    thrust_to_velocity,
    velocity_to_thrust,
)
from usv_docking.control.pid import (
    ControlConfigError,
    ControlError,
    ControlInputError,
    ParamSpec,
    Pid,
    PidGains,
    PidTerms,
    validate_params,
)

__all__ = [
    "CONTROLLER_PARAMS",
    "NODE_PARAMS",
    "SATURATION_POLICIES",
    "BodyTwist",
    "CascadeController",
    "ControlConfigError",
    "ControlError",
    "ControlInputError",
    "ControlInputs",
    "ControlOutput",
    "ControllerConfig",
    "Fault",
    "GateResult",
    "ManualCommand",
    "Mixer",
    "MixerConfig",
    "MixerOutput",
    "Mode",
    "ParamSpec",
    "Pid",
    "PidGains",
    "PidTerms",
    "StampedGoal",
    "ThrustPair",
    "effort_to_pwm",
    "pwm_to_effort",
    "safety_gate",
    "saturate_efforts",
    "thrust_to_velocity",
    "validate_params",
    "velocity_to_thrust",
]
