#pragma once
#include <atomic>
#include <px4_platform_common/defines.h>
#include <px4_platform_common/log.h>

static constexpr int task_id_is_work_queue = -2;
#define PRINT_MODULE_DESCRIPTION(s) ((void)(s))
#define PRINT_MODULE_USAGE_NAME(a, b) ((void)(a), (void)(b))
#define PRINT_MODULE_USAGE_COMMAND(a) ((void)(a))
#define PRINT_MODULE_USAGE_DEFAULT_COMMANDS() ((void)0)

template <class T>
class ModuleBase
{
public:
	virtual ~ModuleBase() = default;
	virtual int print_status() { return 0; }
	static int main(int argc, char *argv[])
	{
		if (argc > 1 && argv[1][0] == 's' && argv[1][2] == 'a') { return T::task_spawn(argc - 1, argv + 1); }
		return T::custom_command(argc - 1, argv + 1);
	}
	static T *get_instance() { return _object.load(); }
	bool should_exit() const { return _exit_requested; }
	void request_stop() { _exit_requested = true; }
	void exit_and_cleanup() { _object.store(nullptr); }
protected:
	static std::atomic<T *> _object;
	static int _task_id;
	bool _exit_requested{false};
};
template <class T> std::atomic<T *> ModuleBase<T>::_object{nullptr};
template <class T> int ModuleBase<T>::_task_id{-1};
