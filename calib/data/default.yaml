# Built-in default: the electrified utility van of the thesis (Table 2), with the
# values the thesis does not give filled in. Units are SI throughout.
# Every key is documented in docs/config.md.

# Used as file stem and as prefix of every generated C symbol: a C identifier.
name: thesis_van

vehicle:
  J_m: 0.1462            # kg m^2, motor + gearbox (Table 2)
  J_w0: 203.48           # kg m^2, wheels + vehicle at mass_nominal (Table 2)
  k: 10556.0             # N m/rad, half-shaft stiffness (Table 2)
  c: 90.0                # N m s/rad, half-shaft damping (Table 2)
  alpha: 0.05            # rad, HALF backlash gap (Table 2 gives 2 x 0.05)
  gear_ratio: 8.658      # -, nominal fixed ratio (Table 2)
  # Not in the thesis. A loaded dynamic radius of 0.33 m is typical of 16"
  # van tyres; with it, J_w0 = 203.48 kg m^2 is m r^2 for m = 1800 kg plus
  # 7.5 kg m^2 of wheels and axles, so 1800 kg is taken as the nominal mass.
  wheel_radius: 0.33     # m
  mass_nominal: 1800.0   # kg, mass at which J_w = J_w0

road_load:
  # Not in the thesis (it names rolling, grade and aerodynamic resistance
  # only). Typical light-commercial values.
  rolling_coefficient: 0.010   # -, rolling resistance coefficient
  grade: 0.0                   # rad, road slope (positive uphill)
  drag_area: 2.2               # m^2, c_d * A_front (c_d ~0.37, A ~6 m^2)
  air_density: 1.2             # kg/m^3
  gravity: 9.81                # m/s^2

motor:
  # Not in the thesis. The thesis requests up to 200 N m; a van traction
  # motor of ~80 kW has about 250 N m peak, regenerating symmetrically.
  torque_min: -250.0     # N m, most negative motor torque (regeneration)
  torque_max: 250.0      # N m

controller:
  # Np and Nc from the thesis (chapter VI). With Np = 30, ts = 10 ms spans
  # 0.3 s, about 1.5 periods of the 5.07 Hz shuffle mode, and is a common
  # ECU task rate.
  ts: 0.01               # s, sample time
  Np: 30                 # -, prediction horizon (samples)
  Nc: 10                 # -, control horizon (samples)
  # Weights of Eq. 35 on e = r - x = [twist error (rad), twist-rate error
  # (rad/s)] and on the change of feedback torque (N m); the LQR uses the
  # same Q, and R on the feedback torque. The thesis does not give them. The
  # twist weight must be > 0 (else the eMPC's integral action has a mode on
  # the unit circle); the rate weight damps the shuffle; R trades damping
  # against responsiveness. These values come from a scan over the thesis
  # scenario (docs/benchmarks.md, "Choice of Q and R"): FF+eMPC settles each event
  # within about one shuffle period, with closed-loop radius ~0.89.
  Q: [[300.0, 0.0], [0.0, 1.0]]
  R: 0.01
  # The sample time must resolve the shuffle mode: at least this many samples
  # per shuffle period at every grid point (here 15 at the lightest mass and
  # lowest ratio). Lower it only knowingly: it is the override for coarse sampling.
  min_samples_per_shuffle_period: 10

observer:
  # Luenberger observer, predictor form (Eq. 45). With poles: null the poles
  # are derived from the plant at every operating point: the shuffle mode's
  # continuous poles with bandwidth_factor x its natural frequency and the
  # given damping, mapped by z = exp(s ts). Faster than the plant so the
  # estimate converges within one shuffle period after contact is regained.
  poles: null            # or two poles: numbers, or [re, im] conjugate pairs
  bandwidth_factor: 2.0  # -, observer / plant natural frequency
  damping: 0.7           # -, observer damping ratio

feedforward:
  # Eq. 21: |rate| = K_ff * sqrt(max(|d|, d_min)). Not given in the thesis;
  # chosen so the ramp times match the ones it reports: the 200 N m tip-in
  # from a -20 N m regenerative request takes 220/(60*sqrt(200)) = 0.26 s,
  # the 80 N m tip-in from 10 N m 0.13 s (thesis: 0.15 s).
  K_ff: 60.0             # N m^0.5 / s
  d_min: 60.0            # N m, floor of |d| in the rate (keeps small requests responsive)
  # rate_limiter, or optimal: calib sweep also fits the compact optimal-feedforward
  # law at every grid point into the sidecar and the C files (docs/optimal_feedforward.md;
  # the C loop runs it in place of the rate limiter).
  kind: rate_limiter
  tap_bound: null        # -, bound on every tap of the law's filter (its noise gain); null: none

grid:
  # Curb (1650 kg) to gross (3150 kg) weight of the van, 150 kg steps so the
  # nominal 1800 kg is a breakpoint.
  mass: {start: 1650.0, stop: 3150.0, count: 11}   # kg
  # Single-speed EV reductions around the thesis' 8.658 (a breakpoint).
  gear_ratio: [6.5, 7.5, 8.658, 9.5, 10.5, 12.0]   # -

verification:
  # A closed loop (plant + observer + controller) passes when its spectral
  # radius is below 1 - stability_margin; at least 1e-6, far above rounding,
  # so no verdict depends on the last bits of a computation.
  stability_margin: 0.001
  # calib verify: the real plant differs from what the map assumes by up to
  # +/-20 % in mass (payload, passengers), +/-20 % in shaft stiffness and
  # +/-30 % in damping (ageing, temperature, part spread).
  robust_mass_fraction: 0.2
  robust_stiffness_fraction: 0.2
  robust_damping_fraction: 0.3
  robust_stability_margin: 1.0e-6   # radius < 1 - 1e-6 over the whole box (>= 1e-6)
  sample_vehicles: 32            # drawn from the box for the batch simulation
  seed: 0
  # Worst case over those vehicles and the scenario's events, FF + eMPC.
  max_settling_time: 1.0         # s
  max_gap_openings: 2
  max_overshoot_pct: 60.0        # %
  # calib verify, empc_lash, with ideal and realistic sensors: worst ratio of its
  # hardest gap closing to FF + eMPC's on the same vehicle, over the box's corners
  # (and the backlash 1 -/+ lash.size_tolerance) at the grid's corners and nominal point;
  # the same over the whole plausible backlash band lash.plausible (1: never harder
  # than FF + eMPC); and the shaft-torque spike of that closing, an absolute limit.
  max_lash_impact_ratio: 0.6
  max_lash_wide_ratio: 1.0
  max_lash_impact_torque: 600.0  # N m
  # Maps with the optimal feedforward's law (feedforward.kind: optimal): over the box's
  # corners at the grid's corners and nominal point, the law's jerk RMS at most this
  # times the rate limiter's, and its shaft time to demand at most this much later.
  max_ff_law_jerk_ratio: 1.05
  max_ff_law_delay: 0.05         # s

ecu:
  # Input plausibility of the ECU loop: a mass estimate or gear ratio outside
  # its band is a faulty signal (AJ_FLAG_FAULT: safe output, observer reset),
  # not a value to clip. null: the grid axis widened by 50 % at each end
  # (mass [1100, 4725] kg, gear ratio [4.33, 18] here). Off the grid but
  # inside the band, a value is clipped to the axis and flagged.
  mass_plausible: null   # kg, [min, max]
  gear_plausible: null   # -, [min, max], min > 0

lash:
  # empc_lash (docs/empc_lash.md): how the
  # backlash gap is crossed when the request reverses the shaft torque.
  impact_torque: 105.0    # N m, shaft-torque spike allowed at the impact of a request of impact_request,
  impact_request: 20.0    # N m    growing as sqrt(|request|) (as FF + eMPC's own impact speed does)
  impact_torque_max: 250.0 # N m, never more than this (large requests)
  impact_request_min: 5.0 # N m, smaller requests approach as fast as this one (sets the longest gap phase)
  traversal_torque: 150.0 # N m, most motor torque used to accelerate and brake in the gap
  size_tolerance: 0.2     # -, backlash size may differ by +/-20 % from vehicle.alpha before it is learnt
  plausible: [0.5, 2.0]   # -, smallest and largest backlash the vehicle may have, x vehicle.alpha
  early_ratio: 1.75       # -, approach at most this x faster where a smaller gap would put the stop
  contact_torque: 10.0    # N m, contact when the filtered shaft-torque estimate (motor side) exceeds this
  detection_filter: 0.15  # -, gain of that estimate's first-order filter per sample
  learning_gain: 0.5      # -, weight of each measured gap on the learnt size (0: no learning)
  side_torque: 5.0        # N m, after start-up or a fault: the side is known once the twist
  side_time: 0.1          # s,   stood beyond what this motor torque gives for this long

sensors:
  # What the ECU reads (docs/sensors.md). ideal: the plant's own speeds and
  # mass (a test setting). realistic: resolver speed with 0.5 rad/s RMS noise,
  # 0.024 rad/s steps and 1x/2x ripple; wheel speed by edge timing of a
  # 48-tooth wheel (0.3 % pitch error) over CAN every 10 ms, one frame late;
  # the mass estimate 5 % high in 10 kg steps. Any field of motor_speed,
  # wheel_speed or mass given here overrides the preset's value.
  preset: ideal
  seed: 0          # noise, tooth pattern and ripple phases (per vehicle)

a2l:
  # Firmware variables the A2L's MEASUREMENTs read (a2ltool --update finds
  # them in the ELF): a variable name, or a member path into one
  # (ecu_state.aj_in). The defaults are the variables of the bundle's
  # aj_example.c; name yours here and the A2L updates without hand edits.
  inputs: aj_example_in     # aj_inputs_t passed to aj_step
  outputs: aj_example_out   # aj_outputs_t it fills (flags bits as well)
  context: aj_example_ctx   # aj_ctx_t of the loop
