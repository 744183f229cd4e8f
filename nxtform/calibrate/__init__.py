"""Motor calibration, named for the verb `nxtform calibrate`; results go to `calibration/`."""
