/* Host run of the PX4 module against the stub headers: each stdin line is one control cycle,
 *   thrust_sp[3] torque_sp[3] omega[3] omega_dot[3] q_wxyz[4] pos_ned[3] vel_ned[3] acc_ned[3] dist_bottom battery_v
 * and the module's actuator_motors.control[0..N_MOTORS-1] is printed per line. */
#include <stdio.h>
#include <string.h>

#include "Px4mixMixer.hpp"

int main()
{
	Px4mixMixer mixer;

	if (!mixer.init()) { return 3; }

	float v[27];

	for (;;) {
		for (int i = 0; i < 27; ++i) {
			if (scanf("%f", &v[i]) != 1) { return 0; }
		}

		vehicle_thrust_setpoint_s th{}; memcpy(th.xyz, &v[0], sizeof(th.xyz));
		vehicle_torque_setpoint_s tq{}; memcpy(tq.xyz, &v[3], sizeof(tq.xyz));
		vehicle_angular_velocity_s av{}; memcpy(av.xyz, &v[6], sizeof(av.xyz)); memcpy(av.xyz_derivative, &v[9], sizeof(av.xyz));
		vehicle_attitude_s att{}; memcpy(att.q, &v[12], sizeof(att.q));
		vehicle_local_position_s lp{};
		lp.x = v[16]; lp.y = v[17]; lp.z = v[18]; lp.vx = v[19]; lp.vy = v[20]; lp.vz = v[21];
		lp.ax = v[22]; lp.ay = v[23]; lp.az = v[24]; lp.dist_bottom = v[25]; lp.dist_bottom_valid = true;
		battery_status_s bat{}; bat.connected = true; bat.voltage_v = v[26];
		uorb_stub_publish(ORB_ID(vehicle_thrust_setpoint), &th);
		uorb_stub_publish(ORB_ID(vehicle_angular_velocity), &av);
		uorb_stub_publish(ORB_ID(vehicle_attitude), &att);
		uorb_stub_publish(ORB_ID(vehicle_local_position), &lp);
		uorb_stub_publish(ORB_ID(battery_status), &bat);
		uorb_stub_publish(ORB_ID(vehicle_torque_setpoint), &tq);
		mixer.ScheduleNow();

		const actuator_motors_s &out = mixer.last_output();

		for (int i = 0; i < PX4MIX_MIXER_N_MOTORS; ++i) { printf(i ? " %.9g" : "%.9g", (double)out.control[i]); }

		printf("\n");
	}
}
