/* eha_replay.c - a host program around the C tick (not firmware: it uses stdio and the clock).
 *
 *   eha_replay VECTORS.csv...        replay golden vector files (eha export) through fresh
 *                                    controllers; every output compared, floats bit for bit.
 *                                    Prints "<file> <ticks> <mismatched ticks>" per file and the
 *                                    first difference; exit 0 when nothing differs, 1 when
 *                                    something does, 2 on a bad file or argument.
 *   eha_replay --random TICKS SEED   TICKS ticks of random inputs over the whole C domain
 *                                    (statuses -1..3, counts and speed 0..65535, with runs of
 *                                    plausible values and of repeats), no reference: for the
 *                                    sanitizer build. Prints the fault bits seen.
 *   eha_replay --time REPEATS FILE   the inputs of FILE REPEATS times; prints the median and the
 *                                    99th percentile of one eha_step (each timed alone) and the
 *                                    mean over untimed loops, in ns.
 *
 * Built by `make c-lib` with the firmware's strict flags, as build/eha_replay_asan under
 * -fsanitize=address,undefined for the tests, and by `make c-check` for timing.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "../eha_controller.h"

#define N_COLUMNS 25
#define N_INT_COLUMNS 19
#define N_WANT_INT 8
#define MAX_LINE 2048
#define MAX_TICKS 200000

typedef struct {
    int32_t adc_status;
    uint16_t counts[EHA_NCH];
    int32_t speed_status;
    uint16_t speed_raw;
    int32_t mode_status;
    uint8_t mode_raw;
    int32_t want_int[N_WANT_INT]; /* digipot_code, gate_a, gate_b, fault, em_state, adc_clipped,
                                   * drive_mode, mode_rejects */
    double want_float[1 + EHA_NX];
} row_t;

static row_t rows[MAX_TICKS];

/* Reads one vector file; returns the number of rows or -1 (message printed). */
static long read_vectors(const char *path, int32_t *policy)
{
    char line[MAX_LINE];
    long n = 0;
    long lineno = 0;
    int header_seen = 0;
    FILE *f = fopen(path, "r");
    *policy = -1;
    if (f == NULL) {
        fprintf(stderr, "%s: cannot open\n", path);
        return -1;
    }
    while (fgets(line, (int)sizeof line, f) != NULL) {
        char *p = line;
        long col;
        long ints[N_INT_COLUMNS];
        double floats[N_COLUMNS - N_INT_COLUMNS];
        lineno++;
        if (line[0] == '#') {
            if (strncmp(line, "# policy:", 9) == 0) {
                *policy = (int32_t)strtol(line + 9, NULL, 10);
            }
            continue;
        }
        if (header_seen == 0) {
            header_seen = 1;
            continue;
        }
        if (n >= MAX_TICKS) {
            fprintf(stderr, "%s: more than %d ticks\n", path, MAX_TICKS);
            fclose(f);
            return -1;
        }
        for (col = 0; col < N_COLUMNS; col++) {
            char *end;
            if (col < N_INT_COLUMNS) {
                ints[col] = strtol(p, &end, 10);
            } else {
                floats[col - N_INT_COLUMNS] = strtod(p, &end);
            }
            if (end == p || (col < N_COLUMNS - 1 && *end != ',')) {
                fprintf(stderr, "%s:%ld: field %ld unreadable\n", path, lineno, col + 1);
                fclose(f);
                return -1;
            }
            p = end + 1;
        }
        rows[n].adc_status = (int32_t)ints[1];
        for (col = 0; col < EHA_NCH; col++) {
            if (ints[2 + col] < 0 || ints[2 + col] > 65535) {
                fprintf(stderr, "%s:%ld: count out of uint16\n", path, lineno);
                fclose(f);
                return -1;
            }
            rows[n].counts[col] = (uint16_t)ints[2 + col];
        }
        rows[n].speed_status = (int32_t)ints[7];
        if (ints[8] < 0 || ints[8] > 65535) {
            fprintf(stderr, "%s:%ld: speed out of uint16\n", path, lineno);
            fclose(f);
            return -1;
        }
        rows[n].speed_raw = (uint16_t)ints[8];
        rows[n].mode_status = (int32_t)ints[9];
        if (ints[10] < 0 || ints[10] > 255) {
            fprintf(stderr, "%s:%ld: mode out of uint8\n", path, lineno);
            fclose(f);
            return -1;
        }
        rows[n].mode_raw = (uint8_t)ints[10];
        for (col = 0; col < N_WANT_INT; col++) {
            rows[n].want_int[col] = (int32_t)ints[11 + col];
        }
        for (col = 0; col < 1 + EHA_NX; col++) {
            rows[n].want_float[col] = floats[col];
        }
        n++;
    }
    fclose(f);
    if (*policy < 0 || header_seen == 0) {
        fprintf(stderr, "%s: no '# policy:' line or no header\n", path);
        return -1;
    }
    return n;
}

/* Bit-for-bit: the float32 output against the vector's value (a float32 written in full). */
static int same_float(float got, double want)
{
    float w = (float)want;
    if ((double)w != want && !(want != want)) {
        return 0; /* not a float32 value at all */
    }
    return memcmp(&got, &w, sizeof got) == 0;
}

static int replay_file(const char *path)
{
    eha_controller_t ctl;
    int32_t policy;
    long n = read_vectors(path, &policy);
    long bad = 0;
    long i;
    if (n < 0) {
        return 2;
    }
    if (eha_init(&ctl, policy) != 0) {
        fprintf(stderr, "%s: policy %ld\n", path, (long)policy);
        return 2;
    }
    for (i = 0; i < n; i++) {
        const row_t *r = &rows[i];
        int32_t got[N_WANT_INT];
        float gotf[1 + EHA_NX];
        int ok = 1;
        int j;
        eha_step(&ctl, r->adc_status, r->counts, r->speed_status, r->speed_raw, r->mode_status, r->mode_raw);
        got[0] = ctl.digipot_code;
        got[1] = ctl.gate_a;
        got[2] = ctl.gate_b;
        got[3] = ctl.fault;
        got[4] = ctl.em_state;
        got[5] = ctl.adc_clipped;
        got[6] = ctl.drive_mode;
        got[7] = ctl.mode_rejects;
        gotf[0] = ctl.force_cmd_n;
        for (j = 0; j < EHA_NX; j++) {
            gotf[1 + j] = ctl.estimate[j];
        }
        for (j = 0; j < N_WANT_INT; j++) {
            ok = ok && got[j] == r->want_int[j];
        }
        for (j = 0; j < 1 + EHA_NX; j++) {
            ok = ok && same_float(gotf[j], r->want_float[j]);
        }
        if (!ok) {
            if (bad == 0) {
                printf("%s: first difference at tick %ld: code %ld gates %ld %ld fault %ld em %ld clip %ld"
                       " force %.9g (vectors %ld %ld %ld %ld %ld %ld %.9g)\n", path, i, (long)got[0],
                       (long)got[1], (long)got[2], (long)got[3], (long)got[4], (long)got[5], (double)gotf[0],
                       (long)r->want_int[0], (long)r->want_int[1], (long)r->want_int[2], (long)r->want_int[3],
                       (long)r->want_int[4], (long)r->want_int[5], r->want_float[0]);
            }
            bad++;
        }
    }
    printf("%s %ld %ld\n", path, n, bad);
    return bad == 0 ? 0 : 1;
}

/* xorshift32: a fixed, portable sequence for a seed */
static uint32_t rng_state = 1u;

static uint32_t rng(void)
{
    uint32_t x = rng_state;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    rng_state = x;
    return x;
}

static int random_run(long ticks, uint32_t seed)
{
    eha_controller_t ctl;
    uint16_t counts[EHA_NCH] = {2048u, 2048u, 2048u, 2048u, 2048u};
    uint16_t speed = 2000u;
    uint16_t seen = 0u;
    long k;
    rng_state = seed != 0u ? seed : 1u;
    if (eha_init(&ctl, (int32_t)(seed % 3u)) != 0) {
        return 2;
    }
    for (k = 0; k < ticks; k++) {
        uint32_t mode = rng() % 16u;
        int32_t adc_status = 0;
        int32_t speed_status = 0;
        int32_t mode_status = 1;                      /* no news */
        uint8_t drive = 1u;
        int j;
        if (mode == 0u) {
            adc_status = (int32_t)(rng() % 5u) - 1;   /* -1..3: unknown, ok, stale, error */
        }
        if (mode == 1u) {
            speed_status = (int32_t)(rng() % 5u) - 1;
        }
        if (mode == 7u) {
            mode_status = (int32_t)(rng() % 5u) - 1;
            drive = (uint8_t)(rng() % 5u);              /* 3, 4: name no mode */
        }
        for (j = 0; j < EHA_NCH; j++) {
            if (mode == 2u) {
                counts[j] = (uint16_t)(rng() & 0xFFFFu);                 /* anything a uint16 holds */
            } else if (mode != 3u) {                                     /* mode 3: all repeat */
                int32_t step = (int32_t)(rng() % 9u) - 4;
                int32_t v = (int32_t)counts[j] + step;
                counts[j] = (uint16_t)(v < 0 ? 0 : (v > 4095 ? 4095 : v));
            }
        }
        if (mode == 4u) {
            speed = (uint16_t)(rng() & 0xFFFFu);
        } else if (mode == 5u) {
            speed = (uint16_t)(rng() % 6001u);
        }
        if (mode == 6u) {
            eha_reset(&ctl);
        }
        seen = (uint16_t)(seen | eha_step(&ctl, adc_status, counts, speed_status, speed, mode_status, drive));
        if (ctl.gate_a > 1u || ctl.gate_b > 1u || (ctl.gate_a != 0u && ctl.gate_b != 0u) || ctl.em_state > 4u
            || ctl.drive_mode > 2u) {
            printf("tick %ld: outputs out of their range\n", k);
            return 1;
        }
    }
    printf("random %ld ticks seed %lu fault bits seen 0x%04x\n", ticks, (unsigned long)seed, (unsigned)seen);
    return 0;
}

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000 + (int64_t)t.tv_nsec;
}

static int cmp_i64(const void *a, const void *b)
{
    int64_t x = *(const int64_t *)a;
    int64_t y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

static int64_t samples[MAX_TICKS];

static int time_file(long repeats, const char *path)
{
    eha_controller_t ctl;
    int32_t policy;
    long n = read_vectors(path, &policy);
    long rep;
    long i;
    long total = 0;
    int64_t t0;
    int64_t t1;
    uint32_t sink = 0u;
    if (n <= 0 || repeats < 1) {
        return 2;
    }
    if (repeats * n > MAX_TICKS) {
        repeats = MAX_TICKS / n;
    }
    for (rep = 0; rep < repeats; rep++) {
        if (eha_init(&ctl, policy) != 0) {
            return 2;
        }
        for (i = 0; i < n; i++) {
            const row_t *r = &rows[i];
            int64_t a = now_ns();
            sink += eha_step(&ctl, r->adc_status, r->counts, r->speed_status, r->speed_raw, r->mode_status,
                             r->mode_raw);
            samples[total++] = now_ns() - a;
        }
    }
    qsort(samples, (size_t)total, sizeof samples[0], cmp_i64);
    t0 = now_ns();
    for (rep = 0; rep < repeats; rep++) {
        (void)eha_init(&ctl, policy);
        for (i = 0; i < n; i++) {
            const row_t *r = &rows[i];
            sink += eha_step(&ctl, r->adc_status, r->counts, r->speed_status, r->speed_raw, r->mode_status,
                             r->mode_raw);
        }
    }
    t1 = now_ns();
    printf("ticks %ld median_ns %lld p99_ns %lld loop_mean_ns %.1f (sink %lu)\n", total,
           (long long)samples[total / 2], (long long)samples[(total * 99) / 100],
           (double)(t1 - t0) / (double)total, (unsigned long)sink);
    return 0;
}

int main(int argc, char **argv)
{
    int rc = 0;
    int i;
    if (argc >= 4 && strcmp(argv[1], "--random") == 0) {
        return random_run(strtol(argv[2], NULL, 10), (uint32_t)strtoul(argv[3], NULL, 10));
    }
    if (argc == 4 && strcmp(argv[1], "--time") == 0) {
        return time_file(strtol(argv[2], NULL, 10), argv[3]);
    }
    if (argc < 2 || argv[1][0] == '-') {
        fprintf(stderr, "usage: eha_replay VECTORS.csv... | --random TICKS SEED | --time REPEATS FILE\n");
        return 2;
    }
    for (i = 1; i < argc; i++) {
        int r = replay_file(argv[i]);
        if (r > rc) {
            rc = r;
        }
    }
    return rc;
}
