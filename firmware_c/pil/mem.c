/* mem.c - the two C library functions the compiler may call on its own in a -nostdlib build
 * (a struct copy, a zeroed array): byte loops, no alignment tricks, no library. The tick calls
 * neither (eha_controller.c uses no library function); gcc may still emit them for loops. */
#include <stddef.h>
#include <stdint.h>

void *memcpy(void *dst, const void *src, size_t n);
void *memset(void *dst, int c, size_t n);

void *memcpy(void *dst, const void *src, size_t n)
{
    volatile uint8_t *d = (volatile uint8_t *)dst;
    const uint8_t *s = (const uint8_t *)src;
    size_t i;
    for (i = 0; i < n; i++) {
        d[i] = s[i];
    }
    return dst;
}

void *memset(void *dst, int c, size_t n)
{
    volatile uint8_t *d = (volatile uint8_t *)dst;
    size_t i;
    for (i = 0; i < n; i++) {
        d[i] = (uint8_t)c;
    }
    return dst;
}
