"""The control loop: the tick (read, estimate, control, actuate, check, write), its
pacing and the real-time set-up of the process. Depends on the block layers (estimation,
control, actuation, safety, telemetry) below it.
"""
