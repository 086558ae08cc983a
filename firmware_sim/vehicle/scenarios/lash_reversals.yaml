# Backlash goals of empc_lash: the request reverses every 0.3 s (a driver
# pumping the pedal), each reversal crossing the gap.
name: lash_reversals
duration: 4.0
initial_speed: 5.0
initial_request: 80.0
events:
  - {name: rev1_out, time: 1.0, request: -20.0}
  - {name: rev2_in, time: 1.3, request: 80.0}
  - {name: rev3_out, time: 1.6, request: -20.0}
  - {name: rev4_in, time: 1.9, request: 80.0}
  - {name: rev5_out, time: 2.2, request: -20.0}
  - {name: rev6_in, time: 2.5, request: 80.0}
