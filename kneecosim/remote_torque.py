"""A prosthesis controller whose knee torque comes from elsewhere: the FSM-IC's state machine runs on as an observer
(its phase and heel strikes segment a trial's cycles and stop its walk at heel strikes, as in every trial) and its
table is the tuner's, but its torque output is a remote controller's command (an Open Source Leg controller served
by :class:`kneecosim.virtual_leg.HostedLeg`)."""

from __future__ import annotations

from kneecosim.tuner.fsm import ProsthesisController


class RemoteTorqueController(ProsthesisController):
    """:class:`~kneecosim.tuner.fsm.ProsthesisController` with the torque output ``torque[0]`` [N·m] (a cell the
    remote's commands write), never its own impedance law; no feed-forward (the remote's law is its own)."""

    def __init__(self, torque: list[float], **kwargs: object) -> None:
        super().__init__(**{**kwargs, "compensation": False})  # type: ignore[arg-type]
        self._remote = torque

    def step(self, t: float, h: float) -> None:
        super().step(t, h)
        self._y[0] = self._remote[0]
