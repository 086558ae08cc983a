# Backlash goals of empc_lash: the thesis tip-out and 200 N m tip-in, each as a
# slow 0.5 s ramp of the request instead of a step (the feedforward's rate
# limit binds less; the gap is crossed while the request still moves).
name: lash_slow_ramp
duration: 7.0
initial_speed: 5.0
initial_request: 80.0
events:
  - {name: tip_out, time: 1.0, request: -20.0, ramp: 0.5}      # to negative contact over 0.5 s
  - {name: tip_in_200, time: 4.0, request: 200.0, ramp: 0.5}   # to positive contact over 0.5 s
