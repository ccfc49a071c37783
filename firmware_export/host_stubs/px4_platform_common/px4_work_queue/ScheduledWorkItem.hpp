#pragma once
namespace px4
{
namespace wq_configurations { struct wq_config_t { const char *name; }; static constexpr wq_config_t rate_ctrl{"wq:rate_ctrl"}; }
/* host stand-in: ScheduleNow() runs the work item synchronously */
class ScheduledWorkItem
{
public:
	ScheduledWorkItem(const char *name, const wq_configurations::wq_config_t &cfg) { (void)name; (void)cfg; }
	virtual ~ScheduledWorkItem() = default;
	void ScheduleNow() { Run(); }
protected:
	virtual void Run() = 0;
};
} // namespace px4
