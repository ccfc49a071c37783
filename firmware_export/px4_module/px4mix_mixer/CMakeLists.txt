# px4mix learned mixer module. Copy the export's px4mix_mixer.{c,h}, px4mix_mixer_quant.h and px4mix_mixer_px4.h
# next to this file (see firmware_export/README.md).
px4_add_module(
	MODULE modules__px4mix_mixer
	MAIN px4mix_mixer
	COMPILE_FLAGS
		-O3
	SRCS
		Px4mixMixer.cpp
		Px4mixMixer.hpp
		px4mix_features.hpp
		px4mix_mixer.c
		px4mix_mixer.h
	DEPENDS
		px4_work_queue
	)
