# Single event: tip-out from 80 N m to a regenerative -20 N m (gap traversal).
name: tip_out
duration: 4.0
initial_speed: 8.0
initial_request: 80.0
events:
  - {name: tip_out, time: 1.0, request: -20.0}
