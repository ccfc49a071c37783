#pragma once
#include <uORB/uORB.h>
namespace uORB
{
class Subscription
{
public:
	explicit Subscription(const orb_metadata *meta) : _meta(meta) {}
	bool update(void *dst)
	{
		unsigned gen = _gen;
		if (!uorb_stub_copy(_meta, dst, &gen) || gen == _gen) { return false; }
		_gen = gen;
		return true;
	}
	bool copy(void *dst) { unsigned g = 0; return uorb_stub_copy(_meta, dst, &g); }
protected:
	const orb_metadata *_meta;
	unsigned _gen{0};
};
} // namespace uORB
