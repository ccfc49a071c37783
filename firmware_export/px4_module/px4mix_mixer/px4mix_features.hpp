/* Mixer input features from PX4 state, by px4mix feature id (px4mix.export.px4gen.FEATURE_IDS).
 * Mirrors px4mix/features.py: world NED, body FRD, q_wxyz = FRD -> NED, ZYX Euler angles. */
#pragma once

#include <math.h>
#include <stdint.h>

#include "px4mix_mixer_px4.h"

namespace px4mix
{

struct State {
	float pos_ned_m[3];
	float vel_ned_mps[3];
	float acc_ned_mps2[3];
	float q_wxyz[4];
	float omega_frd_radps[3];
	float omega_dot_frd_radps2[3];
	float height_agl_m;
	float battery_v;
};

/* Fill x[j] for each feature id in ids[0..n-1]. */
inline void compute_features(const State &s, const int *ids, int n, float *x)
{
	const float w = s.q_wxyz[0], qx = s.q_wxyz[1], qy = s.q_wxyz[2], qz = s.q_wxyz[3];
	const float roll = atan2f(2.f * (w * qx + qy * qz), 1.f - 2.f * (qx * qx + qy * qy));
	float sp = 2.f * (w * qy - qz * qx);
	sp = sp > 1.f ? 1.f : (sp < -1.f ? -1.f : sp);
	const float pitch = asinf(sp);
	const float yaw = atan2f(2.f * (w * qz + qx * qy), 1.f - 2.f * (qy * qy + qz * qz));
	const float p = s.omega_frd_radps[0], q = s.omega_frd_radps[1], r = s.omega_frd_radps[2];
	const float sr = sinf(roll), cr = cosf(roll);
	const float roll_rate = p + (q * sr + r * cr) * tanf(pitch);
	const float pitch_rate = q * cr - r * sr;
	const float yaw_rate = (q * sr + r * cr) / cosf(pitch);
	/* thrust axis (-z of FRD) in NED: minus the third column of R_frd2ned */
	const float ax = -2.f * (qx * qz + w * qy), ay = -2.f * (qy * qz - w * qx), az = -(1.f - 2.f * (qx * qx + qy * qy));
	const float *v = s.vel_ned_mps;
	const float va = v[0] * ax + v[1] * ay + v[2] * az;
	const float tx = v[0] - va * ax, ty = v[1] - va * ay, tz = v[2] - va * az;
	const float vt = sqrtf(tx * tx + ty * ty + tz * tz);

	for (int j = 0; j < n; ++j) {
		float f = 0.f;

		switch (ids[j]) {
		case PX4MIX_FEATURE_Z_M: f = s.height_agl_m; break;
		case PX4MIX_FEATURE_POS_N_M: f = s.pos_ned_m[0]; break;
		case PX4MIX_FEATURE_POS_E_M: f = s.pos_ned_m[1]; break;
		case PX4MIX_FEATURE_POS_D_M: f = s.pos_ned_m[2]; break;
		case PX4MIX_FEATURE_VEL_N_MPS: f = v[0]; break;
		case PX4MIX_FEATURE_VEL_E_MPS: f = v[1]; break;
		case PX4MIX_FEATURE_VEL_D_MPS: f = v[2]; break;
		case PX4MIX_FEATURE_ACC_N_MPS2: f = s.acc_ned_mps2[0]; break;
		case PX4MIX_FEATURE_ACC_E_MPS2: f = s.acc_ned_mps2[1]; break;
		case PX4MIX_FEATURE_ACC_D_MPS2: f = s.acc_ned_mps2[2]; break;
		case PX4MIX_FEATURE_ROLL_RAD: f = roll; break;
		case PX4MIX_FEATURE_PITCH_RAD: f = pitch; break;
		case PX4MIX_FEATURE_YAW_RAD: f = yaw; break;
		case PX4MIX_FEATURE_ROLL_RATE_RADPS: f = roll_rate; break;
		case PX4MIX_FEATURE_PITCH_RATE_RADPS: f = pitch_rate; break;
		case PX4MIX_FEATURE_YAW_RATE_RADPS: f = yaw_rate; break;
		case PX4MIX_FEATURE_P_RADPS: f = p; break;
		case PX4MIX_FEATURE_Q_RADPS: f = q; break;
		case PX4MIX_FEATURE_R_RADPS: f = r; break;
		case PX4MIX_FEATURE_P_DOT_RADPS2: f = s.omega_dot_frd_radps2[0]; break;
		case PX4MIX_FEATURE_Q_DOT_RADPS2: f = s.omega_dot_frd_radps2[1]; break;
		case PX4MIX_FEATURE_R_DOT_RADPS2: f = s.omega_dot_frd_radps2[2]; break;
		case PX4MIX_FEATURE_V_AXIAL_MPS: f = va; break;
		case PX4MIX_FEATURE_V_TRANS_MPS: f = vt; break;
		case PX4MIX_FEATURE_BATTERY_V: f = s.battery_v; break;
		default: f = NAN; break; /* unknown id: quantises to the range centre */
		}

		x[j] = f;
	}
}

} // namespace px4mix
