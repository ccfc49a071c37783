"""PX4 >= 1.14 uORB topic layouts as PX4's logger writes them into ULog 'F' messages.

Field names, types, order and padding are copied from the formats PX4 v1.15-dev (ver_sw_release 0x010F0000)
logged in pyulog's test/sample_px4_events.ulg (msg/*.msg compiled by PX4's uorb generator, which sorts fields by
size and appends ``_padding`` to 8-byte alignment). PX4 1.14 has the same names for every field px4mix maps;
a few fields px4mix leaves at zero differ between releases, which readers tolerate because ULog is self-describing
(pyulog and px4mix's reader address fields by name).
"""

from __future__ import annotations

import enum

from px4mix.logs.ulog.format import ULogFormat

PX4_VER_SW_RELEASE = 0x010F0000  # (major << 24) | (minor << 16) | (patch << 8) | type; the layout's source build

_SPECS: dict[str, str] = {
    "vehicle_local_position": (
        "uint64_t timestamp;uint64_t timestamp_sample;uint64_t ref_timestamp;double ref_lat;double ref_lon;"
        "float x;float y;float z;float[2] delta_xy;float delta_z;float vx;float vy;float vz;float z_deriv;"
        "float[2] delta_vxy;float delta_vz;float ax;float ay;float az;float heading;float heading_var;"
        "float unaided_heading;float delta_heading;float tilt_var;float ref_alt;float dist_bottom;float eph;"
        "float epv;float evh;float evv;float vxy_max;float vz_max;float hagl_min;float hagl_max;bool xy_valid;"
        "bool z_valid;bool v_xy_valid;bool v_z_valid;uint8_t xy_reset_counter;uint8_t z_reset_counter;"
        "uint8_t vxy_reset_counter;uint8_t vz_reset_counter;uint8_t heading_reset_counter;"
        "bool heading_good_for_control;bool xy_global;bool z_global;bool dist_bottom_valid;"
        "uint8_t dist_bottom_sensor_bitfield;bool dead_reckoning;uint8_t[5] _padding0;"
    ),
    "vehicle_global_position": (
        "uint64_t timestamp;uint64_t timestamp_sample;double lat;double lon;float alt;float alt_ellipsoid;"
        "float delta_alt;float eph;float epv;float terrain_alt;uint8_t lat_lon_reset_counter;"
        "uint8_t alt_reset_counter;bool terrain_alt_valid;bool dead_reckoning;uint8_t[4] _padding0;"
    ),
    "vehicle_attitude": (
        "uint64_t timestamp;uint64_t timestamp_sample;float[4] q;float[4] delta_q_reset;"
        "uint8_t quat_reset_counter;uint8_t[7] _padding0;"
    ),
    "vehicle_angular_velocity": (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;float[3] xyz_derivative;"
    ),
    "vehicle_acceleration": (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;uint8_t[4] _padding0;"
    ),
    "sensor_combined": (
        "uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;"
        "int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;"
        "uint32_t accelerometer_integral_dt;uint8_t accelerometer_clipping;uint8_t gyro_clipping;"
        "uint8_t accel_calibration_count;uint8_t gyro_calibration_count;"
    ),
    "vehicle_thrust_setpoint": (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;uint8_t[4] _padding0;"
    ),
    "vehicle_torque_setpoint": (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;uint8_t[4] _padding0;"
    ),
    "actuator_motors": (
        "uint64_t timestamp;uint64_t timestamp_sample;float[12] control;uint16_t reversible_flags;"
        "uint8_t[6] _padding0;"
    ),
    "actuator_outputs": (
        "uint64_t timestamp;uint32_t noutputs;float[16] output;uint8_t[4] _padding0;"
    ),
    "battery_status": (
        "uint64_t timestamp;float voltage_v;float voltage_filtered_v;float current_a;float current_filtered_a;"
        "float current_average_a;float discharged_mah;float remaining;float scale;float time_remaining_s;"
        "float temperature;float[14] voltage_cell_v;float max_cell_voltage_delta;uint32_t custom_faults;"
        "float average_power;float available_energy;float full_charge_capacity_wh;float remaining_capacity_wh;"
        "float design_capacity;float nominal_voltage;uint16_t capacity;uint16_t cycle_count;"
        "uint16_t average_time_to_empty;uint16_t serial_number;uint16_t manufacture_date;"
        "uint16_t state_of_health;uint16_t max_error;uint16_t interface_error;uint16_t faults;"
        "uint16_t average_time_to_full;uint16_t over_discharge_count;bool connected;uint8_t cell_count;"
        "uint8_t source;uint8_t priority;uint8_t id;bool is_powering_off;bool is_required;uint8_t warning;"
        "uint8_t mode;uint8_t[1] _padding0;"
    ),
    "esc_status": (
        "uint64_t timestamp;uint16_t counter;uint8_t esc_count;uint8_t esc_connectiontype;"
        "uint8_t esc_online_flags;uint8_t esc_armed_flags;uint8_t[2] _padding0;esc_report[8] esc;"
    ),
    "vehicle_land_detected": (
        "uint64_t timestamp;bool freefall;bool ground_contact;bool maybe_landed;bool landed;"
        "bool in_ground_effect;bool in_descend;bool has_low_throttle;bool vertical_movement;"
        "bool horizontal_movement;bool rotational_movement;bool close_to_ground_or_skipped_check;bool at_rest;"
        "uint8_t[4] _padding0;"
    ),
    "vehicle_status": (
        "uint64_t timestamp;uint64_t armed_time;uint64_t takeoff_time;uint64_t nav_state_timestamp;"
        "uint32_t valid_nav_states_mask;uint32_t can_set_nav_states_mask;uint16_t failure_detector_status;"
        "uint8_t arming_state;uint8_t latest_arming_reason;uint8_t latest_disarming_reason;"
        "uint8_t nav_state_user_intention;uint8_t nav_state;uint8_t executor_in_charge;uint8_t hil_state;"
        "uint8_t vehicle_type;bool failsafe;bool failsafe_and_user_took_over;uint8_t failsafe_defer_state;"
        "bool gcs_connection_lost;uint8_t gcs_connection_lost_counter;bool high_latency_data_link_lost;"
        "bool is_vtol;bool is_vtol_tailsitter;bool in_transition_mode;bool in_transition_to_fw;"
        "uint8_t system_type;uint8_t system_id;uint8_t component_id;bool safety_button_available;"
        "bool safety_off;bool power_input_valid;bool usb_connected;bool open_drone_id_system_present;"
        "bool open_drone_id_system_healthy;bool parachute_system_present;bool parachute_system_healthy;"
        "bool avoidance_system_required;bool avoidance_system_valid;bool rc_calibration_in_progress;"
        "bool calibration_enabled;bool pre_flight_checks_pass;uint8_t[4] _padding0;"
    ),
}

_NESTED_SPECS: dict[str, str] = {
    "esc_report": (
        "uint64_t timestamp;uint32_t esc_errorcount;int32_t esc_rpm;float esc_voltage;float esc_current;"
        "float esc_temperature;uint16_t failures;uint8_t esc_address;uint8_t esc_cmdcount;uint8_t esc_state;"
        "uint8_t actuator_function;int8_t esc_power;uint8_t[5] _padding0;"
    ),
}

PX4_TOPIC_FORMATS: dict[str, ULogFormat] = {name: ULogFormat.parse(name, spec) for name, spec in _SPECS.items()}
PX4_NESTED_FORMATS: dict[str, ULogFormat] = {n: ULogFormat.parse(n, s) for n, s in _NESTED_SPECS.items()}
PX4_FORMATS: dict[str, ULogFormat] = {**PX4_NESTED_FORMATS, **PX4_TOPIC_FORMATS}


class ArmingState(enum.IntEnum):
    """vehicle_status.arming_state (msg/VehicleStatus.msg, PX4 1.14)."""

    INIT = 0
    STANDBY = 1
    ARMED = 2


class NavState(enum.IntEnum):
    """vehicle_status.nav_state (msg/VehicleStatus.msg NAVIGATION_STATE_*)."""

    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    AUTO_MISSION = 3
    AUTO_LOITER = 4
    AUTO_RTL = 5
    ACRO = 10
    OFFBOARD = 14
    STAB = 15
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18


VEHICLE_TYPE_ROTARY_WING = 1  # vehicle_status.vehicle_type
MAV_TYPE_BY_ROTORS = {4: 2, 6: 13, 8: 14}  # MAV_TYPE_QUADROTOR, HEXAROTOR, OCTOROTOR (MAVLink common.xml)
ACTUATOR_FUNCTION_MOTOR1 = 101  # PWM_MAIN_FUNCn / esc_report.actuator_function value of Motor 1
RELATIVE_TIMESTAMP_INVALID = 0x7FFFFFFF  # sensor_combined.accelerometer_timestamp_relative: no new sample
DIST_BOTTOM_SENSOR_RANGE = 1  # vehicle_local_position.dist_bottom_sensor_bitfield
ESC_MAX = 8  # esc_status.esc[8]
MOTORS_MAX = 12  # actuator_motors.control[12]
OUTPUTS_MAX = 16  # actuator_outputs.output[16]
