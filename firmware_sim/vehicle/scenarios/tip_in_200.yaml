# Single event: tip-in from regeneration (-20 N m) to 200 N m (gap traversal).
name: tip_in_200
duration: 4.0
initial_speed: 8.0
initial_request: -20.0
events:
  - {name: tip_in_200, time: 1.0, request: 200.0}
