#pragma once
/* host stand-in: PX4's perf counters measure elapsed time per call (perf_begin/perf_end, `perf` shell command) */
enum PerfCounterType { PC_COUNT, PC_ELAPSED, PC_INTERVAL };
typedef struct perf_ctr_header *perf_counter_t;
inline perf_counter_t perf_alloc(PerfCounterType, const char *) { return nullptr; }
inline void perf_free(perf_counter_t) {}
inline void perf_begin(perf_counter_t) {}
inline void perf_end(perf_counter_t) {}
inline void perf_print_counter(perf_counter_t) {}
