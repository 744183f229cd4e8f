# Motor calibration, per robot and motor: wheel speed (deg/s) = gain_dps_per_power *
# (|power| - deadband_power) above the deadband. Shipped with the nominal NXT motor (gain 11.0
# deg/s per power unit, deadband 8.0) for the robots of configs/fleet.yaml:
# `nxtform calibrate motors` measures the real ones and rewrites this file (it keeps the
# entries of robots it did not calibrate); see docs/calibration.md.
motors:
  r1:
    left:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
    right:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
  r2:
    left:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
    right:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
  r3:
    left:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
    right:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
  r4:
    left:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
    right:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
  r5:
    left:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
    right:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
  r6:
    left:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
    right:
      gain_dps_per_power: 11.0
      deadband_power: 8.0
