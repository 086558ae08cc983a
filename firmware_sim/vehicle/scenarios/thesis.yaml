# The thesis' manoeuvre sequence (Figs. 7-13 and 17-19), 30 s in all.
# The thesis gives the event times and the 80 N m and 200 N m requests; the
# initial request, the regenerative request and the initial speed are not
# given and are set here (low speed, where shuffle is most noticeable).
name: thesis
duration: 30.0          # s
initial_speed: 5.0      # m/s, vehicle speed at t = 0
initial_request: 10.0   # N m, settled in positive contact at t = 0
events:
  - {name: tip_in_80, time: 10.0, request: 80.0}     # no gap traversal (Figs. 7, 11, 17)
  - {name: tip_out, time: 15.0, request: -20.0}      # regenerative: gap traversal (Figs. 8, 12, 18)
  - {name: tip_in_200, time: 25.0, request: 200.0}   # gap traversal (Figs. 9, 13, 19)
