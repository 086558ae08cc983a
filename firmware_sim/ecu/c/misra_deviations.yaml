# MISRA C:2012 deviations of the ECU loop and the generated map (issue 9).
#
# Checked by tests/test_c_static.py: cppcheck (PyPI cppcheck-py) with its
# MISRA addon over every C source and header of firmware_sim/ecu/c/ (the loop,
# its map type, the simulation-only aj_sim_batch.c), the XCP slave's protocol
# layer (xcp/aj_xcp.c, aj_xcp.h) and the generated default map
# (maps/thesis_van.c, thesis_van.h, aj_record.h), float and double build.
# Every message must be covered by an entry, and every entry must cover
# exactly `count` messages: an undocumented message fails the test, and so
# does an entry that no longer matches (a stale deviation).
#
# An entry with `build: optimal` covers messages of the AJ_FF_LAW build of
# the same map (the optimal feedforward's law compiled in) and is counted
# there; the others are counted in the rate limiter's build.
#
# Fields: rule (MISRA C:2012 rule; a cppcheck check of its own by its id),
# file (repository path of the file the message is in), symbol (the
# function the message is in, or the macro or object declared on its line:
# stable when lines move; a regular expression, matched in full), count
# (messages covered, both precisions together), reason (why the code stays).
deviations:
  - rule: "8.7"
    file: firmware_sim/ecu/c/aj_loop.c
    symbol: aj_init
    count: 1
    reason: >-
      Public entry point (pinned API, aj_loop.h): called from the firmware's
      start-up code (aj_example.c shows it) and the ctypes binding, which are
      outside the analysed translation units; internal linkage would remove it.
  - rule: "8.7"
    file: firmware_sim/ecu/c/aj_loop.c
    symbol: aj_set_map
    count: 1
    reason: >-
      Public entry point (aj_loop.h): the calibration page switch, called by
      the integrator's XCP handling between samples (calib sil's glue, the
      ctypes binding), outside the analysed translation units.
  - rule: "8.7"
    file: firmware_sim/ecu/c/aj_loop.c
    symbol: aj_abi_info
    count: 1
    reason: >-
      Public function for bindings (aj_loop.h): the ctypes binding and the
      emulator check the struct layouts with it; no C caller exists.
  - rule: "8.7"
    file: firmware_sim/ecu/c/aj_sim_batch.c
    symbol: aj_sim_step_batch
    count: 1
    reason: >-
      Simulation-only entry point of the ctypes binding (not in the firmware
      bundle): its only caller is Python, outside every translation unit.
  - rule: "8.7"
    file: firmware_sim/ecu/c/xcp/aj_xcp.c
    symbol: aj_xcp_init
    count: 1
    reason: >-
      Public function of the XCP protocol layer (aj_xcp.h): sets up the slave; called by the platform layer or the ECU's start-up code, outside the
      analysed translation units (the UDP layer is host-only and not analysed).
  - rule: "8.7"
    file: firmware_sim/ecu/c/xcp/aj_xcp.c
    symbol: aj_xcp_command
    count: 1
    reason: >-
      Public function of the XCP protocol layer (aj_xcp.h): the protocol layer's entry point; called by the transport (aj_xcp_udp.c, an ECU's Ethernet or CAN driver), outside the
      analysed translation units (the UDP layer is host-only and not analysed).
  - rule: "8.7"
    file: firmware_sim/ecu/c/xcp/aj_xcp.c
    symbol: aj_xcp_take_events
    count: 1
    reason: >-
      Public function of the XCP protocol layer (aj_xcp.h): called by the application between two samples to apply downloads and page switches, outside the
      analysed translation units (the UDP layer is host-only and not analysed).
  - rule: "8.7"
    file: firmware_sim/ecu/c/xcp/aj_xcp.c
    symbol: aj_xcp_event
    count: 1
    reason: >-
      Public function of the XCP protocol layer (aj_xcp.h): called by the transport after every loop sample to send the DAQ lists, outside the
      analysed translation units (the UDP layer is host-only and not analysed).
  - rule: "2.5"
    file: firmware_sim/ecu/c/aj_loop.c
    symbol: AJ_FF_(CHOOSE|SETTLE)|AJ_TWO_TAPS
    count: 3
    reason: >-
      States and the history length of the optimal feedforward's law (aj_ff_law), used only in the
      AJ_FF_LAW build of an optimal map; the addon's unused-macro check reads
      every definition, also in the rate limiter's build, where the law is
      not compiled. The AJ_FF_LAW build uses both (test_c_static.py analyses it).
  - rule: "2.5"
    file: firmware_sim/ecu/c/aj_loop.h
    symbol: AJ_B_FF_\w+
    count: 6
    reason: >-
      Plausible bands of the optimal feedforward's law tables (aj_init's
      refusals, stated in the public header with the other bands): used only
      in the AJ_FF_LAW build, not in the rate limiter's, which the addon's
      unused-macro check also reads.
  - rule: "2.5"
    file: firmware_sim/ecu/c/aj_loop.h
    symbol: AJ_CTRL_FF
    count: 1
    reason: >-
      Public controller selector (pinned API): the caller passes it to aj_init;
      the loop itself only tests for AJ_CTRL_NONE and AJ_CTRL_FEEDBACK, since
      feedforward runs in every mode but AJ_CTRL_NONE.
  - rule: "8.7"
    file: maps/thesis_van.c
    symbol: thesis_van_ff_law_(lqr|empc)_(slope|taps)
    count: 4
    build: optimal
    reason: >-
      The optimal feedforward's law tables of an AJ_FF_LAW map: the A2L names
      them by symbol (SYMBOL_LINK, read-only VAL_BLKs) so a calibration tool
      shows them from the linker map; they need external linkage though only
      the map's aj_ff_law_t refer to them in this translation unit. Counted in
      the optimal map's build (test_c_static.py, staged_law).
  - rule: "8.7"
    file: maps/thesis_van.c
    symbol: thesis_van_(K0|K1|gamma|K_lqr0|K_lqr1|lqr_gamma)
    count: 6
    reason: >-
      Calibration tables: the A2L (codegen/a2l.py) names every table by symbol
      (SYMBOL_LINK) as a MAP, so a calibration tool finds it in the linker map;
      they need external linkage though only one map struct refers to them in
      C (the tables both maps share are referred to twice, which cppcheck does
      not report).
