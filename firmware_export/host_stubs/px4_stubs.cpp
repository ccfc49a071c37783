/* host store behind the uORB stand-ins */
#include <map>
#include <string>
#include <string.h>
#include <vector>
#include <drivers/drv_hrt.h>
#include <uORB/uORB.h>

namespace
{
struct Slot { std::vector<unsigned char> data; unsigned generation{0}; };
/* keyed by topic name: ORB_DECLARE gives every translation unit its own metadata object */
std::map<std::string, Slot> &store() { static std::map<std::string, Slot> s; return s; }
hrt_abstime now_us = 0;
}

void uorb_stub_publish(const orb_metadata *meta, const void *data)
{
	Slot &s = store()[meta->o_name];
	s.data.assign((const unsigned char *)data, (const unsigned char *)data + meta->o_size);
	s.generation++;
}

bool uorb_stub_copy(const orb_metadata *meta, void *data, unsigned *generation)
{
	auto it = store().find(meta->o_name);
	if (it == store().end() || it->second.generation == 0) { return false; }
	memcpy(data, it->second.data.data(), meta->o_size);
	*generation = it->second.generation;
	return true;
}

hrt_abstime hrt_absolute_time() { return now_us += 1000; }
