# Manoeuvres for `calib identify` (docs/identify.md): with the anti-jerk
# controller off, a tip-out through the backlash gap (the gap's size) and a
# tip-in back through it (shuffle frequency and damping), each after a
# stretch of steady torque, 10 s in all (the trace a test driver logs).
name: identify
duration: 10.0          # s
initial_speed: 5.0      # m/s, low speed: the shuffle is most visible there
initial_request: 40.0   # N m, settled in positive contact at t = 0
events:
  - {name: tip_out, time: 2.0, request: -40.0}    # coast-down to regeneration: through the gap
  - {name: tip_in, time: 6.0, request: 120.0}     # back to drive: through the gap again
