"""kneecosim's generic co-simulation engine: components, systems, the master and its native loop, the
recorder, real-time pacing, FMU and Python components, the hardware-in-the-loop adapter, protocol and emulator,
a goniometer sensor, executors and the resumable batch (``docs/architecture.md``, "Layers"). The command line
is the application's (``kneecosim/cli.py``)."""
