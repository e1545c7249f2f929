"""Control laws of both CyberCarpet papers and the composed :class:`Controller`."""

from cybercarpet.control.controllers import (
    ACCELERATION_LAWS,
    FEEDBACK_LAWS,
    BacksteppingLaw,
    CascadedLaw,
    Command,
    Controller,
    ControllerState,
    DeadZone,
    DecouplingLaw,
    DecouplingPILaw,
    Feedforward,
    Measurement,
    NoControl,
    SignLaw,
    SingularityError,
    SmoothLaw,
)

__all__ = [
    "ACCELERATION_LAWS",
    "FEEDBACK_LAWS",
    "BacksteppingLaw",
    "CascadedLaw",
    "Command",
    "Controller",
    "ControllerState",
    "DeadZone",
    "DecouplingLaw",
    "DecouplingPILaw",
    "Feedforward",
    "Measurement",
    "NoControl",
    "SignLaw",
    "SingularityError",
    "SmoothLaw",
]
