"""The run directory's stable columns and summary keys (README, outputs)."""

TRUTH_COLUMNS = (
    "t_s lat_deg lon_deg h_m vn_mps ve_mps vd_mps roll_deg pitch_deg yaw_deg "
    "fx_mps2 fy_mps2 fz_mps2 wx_radps wy_radps wz_radps"
).split()
GBAS_COLUMNS = (
    "run t_s available n_sats lat_deg lon_deg h_m sigma_vert_m sigma_lat_m vpl_h0_m vpl_h1_m "
    "lpl_h0_m lpl_h1_m vpl_m lpl_m"
).split()
NAV_COLUMNS = (
    "run t_s lat_deg lon_deg h_m vn_mps ve_mps vd_mps roll_deg pitch_deg yaw_deg err_n_m err_e_m "
    "err_d_m sigma_n_m sigma_e_m sigma_d_m gbas_available vpl_m lpl_m vpl_alert lpl_alert"
).split()
RUN_KEYS = {"scenario", "runs", "wall_s", "verdict", "configs"}
CONFIG_KEYS = {
    "imu_count",
    "err_h_rms_m",
    "err_v_rms_m",
    "err_v_max_m",
    "vpl_max_m",
    "lpl_max_m",
    "epochs",
    "mi_epochs",
    "hmi_epochs",
    "alert_epochs",
    "availability",
    "longest_bridged_outage_s",
}
