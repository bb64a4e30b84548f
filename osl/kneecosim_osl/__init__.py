"""kneecosim's side of the Open Source Leg SDK (``opensourceleg`` 3.5.0), run in ``.venv-osl`` (``make osl``).

- :mod:`kneecosim_osl.virtual_leg`: direction one, the virtual leg as OSL hardware: an SDK actuator
  (:class:`~kneecosim_osl.virtual_leg.VirtualActuator`) and sensors backed by kneecosim's walker co-simulation,
  which runs in kneecosim's own environment (``kneecosim virtual-leg``) behind a UDP socket.
- :mod:`kneecosim_osl.bench`: direction two, ``python -m kneecosim_osl.bench``: a device speaking kneecosim's
  HIL protocol (``docs/hil-protocol.md``) that drives an SDK actuator, so that ``kneecosim tune --actuator
  udp://...`` tunes on an Open Source Leg.
- :mod:`kneecosim_osl.simulated`: a test double of an actuator's physics behind the SDK's ``ActuatorBase``.

Nothing here imports kneecosim's numpy-2 packages: the only shared code is two standard-library-only modules of
kneecosim's ``cosim/``, loaded from their files (:mod:`kneecosim_osl.shared`): the wire protocol
(:mod:`kneecosim_osl.protocol`) and the real-time scheduling of paced loops (:mod:`kneecosim_osl.realtime`). Why
the split: ``docs/osl.md``.
"""
