#pragma once
#define __EXPORT
#define PX4_OK 0
#define PX4_ERROR (-1)
#ifndef MODULE_NAME
#define MODULE_NAME "px4mix_mixer"
#endif
