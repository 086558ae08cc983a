# Single event: tip-in to 80 N m without gap traversal.
name: tip_in_80
duration: 4.0
initial_speed: 5.0
initial_request: 10.0
events:
  - {name: tip_in_80, time: 1.0, request: 80.0}
