#pragma once
#include <uORB/uORB.h>
struct battery_status_s {
	uint64_t timestamp;
	bool connected;
	float voltage_v;
	float current_a;
	float remaining;
};
ORB_DECLARE(battery_status, battery_status_s);
