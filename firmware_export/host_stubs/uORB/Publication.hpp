#pragma once
#include <uORB/uORB.h>
namespace uORB
{
template <class T>
class Publication
{
public:
	explicit Publication(const orb_metadata *meta) : _meta(meta) {}
	bool publish(const T &data) { uorb_stub_publish(_meta, &data); return true; }
private:
	const orb_metadata *_meta;
};
} // namespace uORB
