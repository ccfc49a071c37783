#pragma once
#include <uORB/uORB.h>
struct actuator_motors_s {
	uint64_t timestamp;
	uint64_t timestamp_sample;
	uint16_t reversible_flags;
	static constexpr int NUM_CONTROLS = 12;
	float control[12];
};
ORB_DECLARE(actuator_motors, actuator_motors_s);
