/* px4mix learned mixer: evaluates the exported fixed-point tables each rate-control cycle and publishes
 * actuator_motors (replaces the control allocator's output for multicopters). */
#pragma once

#include <px4_platform_common/defines.h>
#include <px4_platform_common/module.h>
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
#include <drivers/drv_hrt.h>
#include <perf/perf_counter.h>
#include <uORB/Publication.hpp>
#include <uORB/Subscription.hpp>
#include <uORB/SubscriptionCallback.hpp>
#include <uORB/topics/actuator_motors.h>
#include <uORB/topics/battery_status.h>
#include <uORB/topics/vehicle_angular_velocity.h>
#include <uORB/topics/vehicle_attitude.h>
#include <uORB/topics/vehicle_local_position.h>
#include <uORB/topics/vehicle_thrust_setpoint.h>
#include <uORB/topics/vehicle_torque_setpoint.h>

#include "px4mix_mixer.h"
#include "px4mix_mixer_px4.h"
#include "px4mix_features.hpp"

class Px4mixMixer : public ModuleBase<Px4mixMixer>, public px4::ScheduledWorkItem
{
public:
	Px4mixMixer();
	~Px4mixMixer() override;

	static int task_spawn(int argc, char *argv[]);
	static int custom_command(int argc, char *argv[]);
	static int print_usage(const char *reason = nullptr);

	bool init();
	int print_status() override;

	/* last published commands, for tests and status */
	const actuator_motors_s &last_output() const { return _last_out; }

private:
	void Run() override;
	void gather_state(px4mix::State &s) const;

	static constexpr int N_X = PX4MIX_MIXER_N_X;
	static constexpr int N_XA = N_X > 0 ? N_X : 1;

	uORB::SubscriptionCallbackWorkItem _torque_sp_sub{this, ORB_ID(vehicle_torque_setpoint)};
	uORB::Subscription _thrust_sp_sub{ORB_ID(vehicle_thrust_setpoint)};
	uORB::Subscription _angular_velocity_sub{ORB_ID(vehicle_angular_velocity)};
	uORB::Subscription _attitude_sub{ORB_ID(vehicle_attitude)};
	uORB::Subscription _local_position_sub{ORB_ID(vehicle_local_position)};
	uORB::Subscription _battery_status_sub{ORB_ID(battery_status)};
	uORB::Publication<actuator_motors_s> _actuator_motors_pub{ORB_ID(actuator_motors)};

	vehicle_thrust_setpoint_s _thrust_sp{};
	vehicle_angular_velocity_s _angular_velocity{};
	vehicle_attitude_s _attitude{};
	vehicle_local_position_s _local_position{};
	battery_status_s _battery_status{};
	actuator_motors_s _last_out{};

	perf_counter_t _cycle_perf{perf_alloc(PC_ELAPSED, MODULE_NAME ": cycle")};
	perf_counter_t _kernel_perf{perf_alloc(PC_ELAPSED, MODULE_NAME ": kernel")};
};
