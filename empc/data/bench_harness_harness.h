/**
 * @file harness.h
 * @brief empc bench: what the start-up file gives the bare-metal benchmark mains.
 */
#ifndef BENCH_HARNESS_H
#define BENCH_HARNESS_H

#include <stdint.h>

void bench_puts(const char *s);
void bench_put_hex(const uint32_t *w, uint32_t n);
void bench_exit(int code);
void bench_mark(void);
uint32_t bench_stack_high_water(void);
uint32_t bench_heap_used(void);
extern uint32_t _stack_top;

#endif /* BENCH_HARNESS_H */
