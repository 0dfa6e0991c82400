"""The paper's mission sequence: "monitoring only" at about 20 s, then the "sun pointing
maneuver" at about 90 s or once attitude lock is reported, whichever is later.

Parameters (a scenario's ``params`` table overrides them): ``monitor_at_s`` (20), ``lock_timeout_s``
(sim seconds after MONITOR to see ``att_lock == 1``; 60), ``sun_point_at_s`` (90),
``sun_error_deg`` (1.0), ``sun_timeout_s`` (sim seconds after SUN_POINT to get the sun error
below it; 300; 0 skips the wait).
"""

import math


def procedure(
    ground,
    monitor_at_s=20.0,
    lock_timeout_s=60.0,
    sun_point_at_s=90.0,
    sun_error_deg=1.0,
    sun_timeout_s=300.0,
):
    ground.wait_until(monitor_at_s)
    accepted = ground.value("ADCS_HK.cmd_accept") or 0
    ground.log("SET_MODE MONITOR (monitoring only)")
    ground.send("SET_MODE", mode="MONITOR")
    ground.wait_for("ADCS_HK.cmd_accept", lambda n: n > accepted, timeout_s=5.0)
    ground.wait_for("ADCS_HK.mode", lambda m: m == "MONITOR", timeout_s=5.0)
    ground.log("MONITOR accepted; waiting for attitude lock")
    ground.wait_for("ADCS_HK.att_lock", lambda v: v == 1, timeout_s=lock_timeout_s)
    ground.log(f"attitude lock reported at t = {ground.now_s():.1f} s")

    ground.wait_until(max(sun_point_at_s, ground.now_s()))
    ground.log("SET_MODE SUN_POINT (sun pointing maneuver)")
    ground.send("SET_MODE", mode="SUN_POINT")
    ground.wait_for("ADCS_HK.mode", lambda m: m == "SUN_POINT", timeout_s=5.0)
    ground.log("SUN_POINT accepted")
    if sun_timeout_s > 0:
        limit = math.radians(sun_error_deg)
        err = ground.wait_for(
            "ADCS_HK.sun_error_rad", lambda e: 0.0 <= e < limit, timeout_s=sun_timeout_s
        )
        ground.log(
            f"sun error {math.degrees(err):.3f} deg < {sun_error_deg} deg "
            f"at t = {ground.now_s():.1f} s"
        )
