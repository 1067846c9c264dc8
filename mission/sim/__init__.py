"""The simulation: the same decision code as in the field (planner, RunnerCore, perception, the
leader's servo step), flown against simulated vehicles, rope, wind, GPS and litter. Two modes:

Fast mode (``mission simulate --fast``, one process, simulated clock; the ablation):
    fast.py          the flight loop: both robots' cores, the in-memory link and ground, the leader step
    world.py         the world stepped in-process: two PX4 vehicles + the rope + wind, GPS, litter
    ablation.py      N randomised fast flights per planner weight w (the paper's table)

Real-time mode (``mission simulate``, separate processes, wall clock: the field stack itself):
    realtime.py      the orchestrator: writes the configs, starts, watches and stops the processes
    procs.py         process supervision (start, watch, SIGINT -> SIGTERM -> SIGKILL)
    world_process.py the world as its own process: two mock PX4s (MAVLink) coupled by the rope
    sim_runner.py    a robot's `mission run` with robot 1's camera simulated
    camera_feed.py   robot 1's simulated camera: frames rendered from the world process's truth

Shared by both modes (and by the tests' mock autopilot):
    settings.py      the scenario's ``simulation:`` section
    dynamics.py      point-mass multicopter with PX4's cascaded position controller (pure)
    px4.py           PX4's flight-mode logic (pure); params.py its parameters as the mock serves them
    autopilot.py     the mock autopilot: MAVLink 2 over UDP around dynamics.py and px4.py
                     (`mission autopilot`, the tests, the real-time world process)
    rope_coupling.py the rope's force on each attachment point (quasi-static catenary)
    disturbances.py  wind and GPS errors; litter.py the floating litter and its capture
    recording.py     what a flight leaves behind; report.py the files and figures written from it

Later (not this session's layout, noted in docs/decisions.md): ``sim/fast/``, ``sim/realtime/`` and
``sim/models/`` packages would make the mode of each file show in its path.
"""
