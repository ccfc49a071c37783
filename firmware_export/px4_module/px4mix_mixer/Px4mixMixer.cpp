#include "Px4mixMixer.hpp"

#include <math.h>

#include "px4mix_mixer_quant.h"

static constexpr float kSetpointToWrench[4][6] = PX4MIX_MIXER_SETPOINT_TO_WRENCH;
static constexpr int kFeatureIds[] = PX4MIX_MIXER_FEATURE_IDS;

Px4mixMixer::Px4mixMixer() :
	ScheduledWorkItem(MODULE_NAME, px4::wq_configurations::rate_ctrl)
{
}

Px4mixMixer::~Px4mixMixer()
{
	perf_free(_cycle_perf);
	perf_free(_kernel_perf);
}

bool Px4mixMixer::init()
{
	if (!PX4MIX_MIXER_SETPOINT_TO_WRENCH_VALID) {
		PX4_ERR("export has no vehicle: re-export with --vehicle to get the setpoint -> wrench matrix");
		return false;
	}

	if (!_torque_sp_sub.registerCallback()) {
		PX4_ERR("callback registration failed");
		return false;
	}

	return true;
}

void Px4mixMixer::gather_state(px4mix::State &s) const
{
	const vehicle_local_position_s &lp = _local_position;
	s.pos_ned_m[0] = lp.x; s.pos_ned_m[1] = lp.y; s.pos_ned_m[2] = lp.z;
	s.vel_ned_mps[0] = lp.vx; s.vel_ned_mps[1] = lp.vy; s.vel_ned_mps[2] = lp.vz;
	s.acc_ned_mps2[0] = lp.ax; s.acc_ned_mps2[1] = lp.ay; s.acc_ned_mps2[2] = lp.az;
	s.height_agl_m = lp.dist_bottom_valid ? lp.dist_bottom : -lp.z;

	for (int i = 0; i < 4; ++i) { s.q_wxyz[i] = _attitude.q[i]; }

	for (int i = 0; i < 3; ++i) {
		s.omega_frd_radps[i] = _angular_velocity.xyz[i];
		s.omega_dot_frd_radps2[i] = _angular_velocity.xyz_derivative[i];
	}

	s.battery_v = _battery_status.connected ? _battery_status.voltage_v : NAN;
}

void Px4mixMixer::Run()
{
	if (should_exit()) {
		_torque_sp_sub.unregisterCallback();
		exit_and_cleanup();
		return;
	}

	vehicle_torque_setpoint_s torque_sp;

	if (!_torque_sp_sub.update(&torque_sp)) {
		return;
	}

	perf_begin(_cycle_perf);
	_thrust_sp_sub.update(&_thrust_sp);
	_angular_velocity_sub.update(&_angular_velocity);
	_attitude_sub.update(&_attitude);
	_local_position_sub.update(&_local_position);
	_battery_status_sub.update(&_battery_status);

	const float sp[6] = {torque_sp.xyz[0], torque_sp.xyz[1], torque_sp.xyz[2],
			     _thrust_sp.xyz[0], _thrust_sp.xyz[1], _thrust_sp.xyz[2]
			    };
	float u[4];

	for (int i = 0; i < 4; ++i) {
		u[i] = 0.f;

		for (int j = 0; j < 6; ++j) { u[i] += kSetpointToWrench[i][j] * sp[j]; }
	}

	px4mix::State state{};
	gather_state(state);
	float x[N_XA] {};
	px4mix::compute_features(state, kFeatureIds, N_X, x);

	int16_t u_q[4], x_q[N_XA] {}, cmd_q[PX4MIX_MIXER_N_MOTORS];
	px4mix_mixer_quantize_u(u, u_q);
	px4mix_mixer_quantize_x(x, x_q);

	perf_begin(_kernel_perf);
	px4mix_mixer_mix(u_q, x_q, cmd_q);
	perf_end(_kernel_perf);

	actuator_motors_s out{};
	out.timestamp_sample = torque_sp.timestamp_sample;

	for (int i = 0; i < actuator_motors_s::NUM_CONTROLS; ++i) {
		out.control[i] = i < PX4MIX_MIXER_N_MOTORS ? ldexpf((float)cmd_q[i], -PX4MIX_MIXER_OUT_FRAC) : NAN;
	}

	out.timestamp = hrt_absolute_time();
	_actuator_motors_pub.publish(out);
	_last_out = out;
	perf_end(_cycle_perf);
}

int Px4mixMixer::task_spawn(int argc, char *argv[])
{
	(void)argc;
	(void)argv;
	Px4mixMixer *instance = new Px4mixMixer();

	if (instance) {
		_object.store(instance);
		_task_id = task_id_is_work_queue;

		if (instance->init()) {
			return PX4_OK;
		}

		delete instance;
	}

	_object.store(nullptr);
	_task_id = -1;
	return PX4_ERROR;
}

int Px4mixMixer::print_status()
{
	perf_print_counter(_cycle_perf);
	perf_print_counter(_kernel_perf);
	return 0;
}

int Px4mixMixer::custom_command(int argc, char *argv[])
{
	(void)argc;
	(void)argv;
	return print_usage("unknown command");
}

int Px4mixMixer::print_usage(const char *reason)
{
	if (reason) {
		PX4_WARN("%s\n", reason);
	}

	PRINT_MODULE_DESCRIPTION("Learned motor mixer exported by px4mix: publishes actuator_motors from the "
				 "thrust/torque setpoints and the vehicle state (fixed-point tables, bit-exact with px4mix).");
	PRINT_MODULE_USAGE_NAME("px4mix_mixer", "controller");
	PRINT_MODULE_USAGE_COMMAND("start");
	PRINT_MODULE_USAGE_DEFAULT_COMMANDS();
	return 0;
}

extern "C" __EXPORT int px4mix_mixer_main(int argc, char *argv[])
{
	return Px4mixMixer::main(argc, argv);
}
