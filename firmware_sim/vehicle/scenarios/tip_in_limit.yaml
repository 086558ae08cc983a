# Single event: tip-in from regeneration to the motor's peak torque (250 N m
# in the default config), so the feedback runs into the torque limit: where
# an implicit MPC that knows the limit can differ from the clipped eMPC.
name: tip_in_limit
duration: 4.0
initial_speed: 8.0
initial_request: -20.0
events:
  - {name: tip_in_limit, time: 1.0, request: 250.0}
