"""The sim-worker runtime: many SimSessions in one process behind Zenoh, ticked at 100 Hz on deadlines.

| module | role |
|---|---|
| `scheduler.py` | DeadlineScheduler: drift-free 100 Hz deadlines, late ticks, catch-up, tick rate, stage timings |
| `cpu.py` | CPU policies: helpers SCHED_BATCH (never preempting a tick); the tick thread real-time where granted |
| `keepawake.py` | keepers: one SCHED_IDLE spinner a core, so cores never go idle; a starved one steps aside |
| `processes.py` | terminate_all: SIGTERM child processes together, then wait, SIGKILL the ones that stay |
| `wakeprobe.py` | the bare deadline: a thread with no work woken every tick (the load benchmark's baseline) |
| `render.py` | SessionState (body poses after mj_kinematics, float32), serialised straight from MjData; poses back |
| `protocol.py` | the worker-level keys (open/close a session) and the ControlMode <-> mode names |
| `runtime.py` | WorkerRuntime: hosted sessions, their Zenoh input/state/control/events, load, liveliness, drain |
| `settings.py` | WorkerSettings (VRX_WORKER_*), ZenohSettings (VRX_ZENOH_*), the Zenoh config they make |
| `client.py` | HeadsetClient: a fake headset speaking Zenoh, driven by a scripted operator at 72 Hz |
| `__main__.py` | `python -m vrx_sim.worker`: one worker process until SIGTERM/SIGINT, JSON log lines on stderr |
"""
