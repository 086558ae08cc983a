# Backlash goals of empc_lash (docs/empc_lash.md): a tip-out and a tip-in, each through the gap, at the lightest grid mass, lowest gear ratio
# of the built-in vehicle's grid.
name: lash_light_low
duration: 7.0
initial_speed: 8.0
initial_request: 80.0
mass: 1650.0
gear_ratio: 6.5
events:
  - {name: tip_out, time: 1.0, request: -20.0}     # gap traversal to negative contact
  - {name: tip_in_200, time: 4.0, request: 200.0}  # gap traversal to positive contact
