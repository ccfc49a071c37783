#pragma once
#include <uORB/Subscription.hpp>
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
namespace uORB
{
class SubscriptionCallbackWorkItem : public Subscription
{
public:
	SubscriptionCallbackWorkItem(px4::ScheduledWorkItem *item, const orb_metadata *meta) : Subscription(meta), _item(item) {}
	bool registerCallback() { return _item != nullptr; }
	void unregisterCallback() {}
private:
	px4::ScheduledWorkItem *_item;
};
} // namespace uORB
