"""What `nxtform doctor` checks before a lab's first run: one module per job, each giving rows.

Here, between the commands and the run-time packages, because the checks see bricks (drive),
the camera (vision) and a flight's own resolution of its devices (`nxtform.runtime.devices`),
and the dry run reaches the simulated world only as a flight does (`nxtform.simlink`). Every
check reads the system through `System` (a root folder, default `/`), so tests build a fake one.
"""
