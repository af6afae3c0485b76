"""cosim.telemetry — the navigator and its sensors on MAVLink 2, as an aircraft would report them.

Modules
-------
``mavlink``
    `TelemetryEpoch` (what the loop fills at each navigator output epoch) and `MavlinkEncoder`
    (pymavlink's generated ``common`` dialect; no sockets, no files, no ``mavutil``).
``sinks``
    `TelemetryStream`: the run's ``telemetry.tlog`` (always) and a live pymavlink link
    (optional, paced with a speed factor); `load_signing_key` for MAVLink 2 signing.
``replay``
    `replay_log` (``cosim replay``), `read_tlog`, `load_tlog`, `tlog_to_frames`.

Conventions on the wire
-----------------------
- Time: every time field is the *simulated* instant: ``time_boot_ms`` = ``t_s`` since the
  scenario start; ``time_usec`` / ``time_unix_usec`` and the tlog record stamps are UNIX µs of
  the scenario ``epoch_utc`` + ``t_s`` (`cosim.timebase`), so a replay shows the flight's own time.
- Heights: ``alt`` fields are MSL (ellipsoidal height minus the scenario's constant geoid
  undulation), ``alt_ellipsoid`` is WGS-84, ``relative_alt`` is the height above the LTP.
- GBAS fix: GPS_RAW_INT fix_type 4 (DGPS) while available, 1 (NO_FIX) during outages;
  ``h_acc`` = σ_lat and ``v_acc`` = σ_vert, the **1-σ** broadcast GBAS error model, in mm.
- Protection levels: **no standard MAVLink message carries protection levels or alert limits**,
  so cosim sends them as NAMED_VALUE_FLOAT named ``VPL``, ``LPL``, ``VAL``, ``LAL`` (metres,
  ``time_boot_ms`` = ``t_s``), at ``[telemetry] integrity_hz``.
- Events: STATUSTEXT, CRITICAL when VPL > VAL or LPL > LAL begins, NOTICE when it ends, WARNING
  at a GBAS outage start, INFO when the fix returns, ERROR when the IMU fault detector alarms
  or excludes an IMU.
- Rates: ``[telemetry] *_hz`` in Hz of simulated time (0 = off); HIGHRES_IMU goes once per IMU
  (extension ``id`` = 0-based IMU index) at ``highres_imu_hz``.

Reference: MAVLink common.xml and the pymavlink tlog format (docs/references.md).
"""
