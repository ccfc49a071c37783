#pragma once
#include <stddef.h>
#include <stdint.h>
struct orb_metadata { const char *o_name; size_t o_size; };
#define ORB_ID(name) (&__orb_##name)
#define ORB_DECLARE(name, type) static const orb_metadata __orb_##name{#name, sizeof(type)}
/* host store (px4_stubs.cpp): last message and a generation counter per topic */
void uorb_stub_publish(const orb_metadata *meta, const void *data);
bool uorb_stub_copy(const orb_metadata *meta, void *data, unsigned *generation);
