# Backlash goals of empc_lash: from regenerative braking to drive and back at
# the heaviest grid mass, with requests as small as the traversal needs (a
# traversal torque equal to the request must not count as delivered).
name: lash_regen_drive
duration: 7.0
initial_speed: 8.0
initial_request: -40.0
mass: 3150.0
gear_ratio: 10.5
events:
  - {name: regen_to_drive, time: 1.0, request: 40.0}   # to positive contact
  - {name: drive_to_regen, time: 4.0, request: -40.0}  # to negative contact
