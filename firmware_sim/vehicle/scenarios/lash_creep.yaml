# Backlash goals of empc_lash: creeping at 0.1 m/s (a parking manoeuvre), the
# request reverses from a creep torque to a light regenerative one and back.
# The wheel then turns 0.3 rad/s: an edge-timed wheel speed sees a tooth
# every 0.4 s.
name: lash_creep
duration: 5.0
initial_speed: 0.1
initial_request: 30.0
events:
  - {name: creep_out, time: 1.0, request: -10.0}   # to negative contact
  - {name: creep_in, time: 2.5, request: 30.0}     # back to positive contact
