/* The emulator's C kernel (pedsnn/events/kernel.py): the per-pixel frame step, the events, the
   leak's normal draws and the event file's chunks, one pass each.

   The arithmetic is the NumPy path's, operation for operation and in the same precision (float32
   leak products, float64 low-pass, diff and division), compiled without FMA contraction
   (-ffp-contract=off), so both paths give the same bits; tests compare them event for event.
   Pixel indices are int32: EventEmulator uses this kernel for frames under 2^31 pixels. */

#include <math.h>
#include <stdint.h>
#include <string.h>

/* frame (float32, 0..255 whole numbers expected) -> uint8; 0 if a value is not a whole number in
   0..255 (or NaN): the caller then takes the checking path. */
int to_u8(int64_t n, const float *f, uint8_t *out) {
    int ok = 1;
    for (int64_t i = 0; i < n; i++) {  /* branch-free, so it vectorises */
        float v = f[i];
        float c = v > 0.0f ? v : 0.0f;  /* NaN -> 0 */
        c = c < 255.0f ? c : 255.0f;
        uint8_t u = (uint8_t)(int32_t)c;
        out[i] = u;
        ok &= (float)u == v;
    }
    return ok;
}

/* floor(a / b) for a >= b > 0, as Python's float // (see emulate._floor_div_exact) */
static inline int32_t floor_div_exact(double a, double b) {
    double q = floor(a / b);
    if (q * b > a) q -= 1.0;
    return (int32_t)q;
}

/* One frame: lp = a[I] lp + b[I]; base -= Δt (rate_pix (1 - jitter z)) θ_on (z: the frame's N(0,1)
   draws, NULL when the leak is off); diff = lp - base; the pixels with n_on >= 1 and n_off >= 1,
   ascending, with their counts. update_base: add the counts' thresholds to base here (0 when a
   refractory filter may drop some: the caller does it).
   stats = {pixels on, pixels off, largest count, events}. */
void frame_step(int64_t n, const uint8_t *frame, const double *a_lut, const double *b_lut, double *lp,
                double *base, const float *z, const float *rate, float jitter, float dt, const float *pos,
                const float *neg, int update_base, int32_t *idx_on, int32_t *cnt_on, int32_t *idx_off,
                int32_t *cnt_off, int64_t *stats) {
    int64_t n_on = 0, n_off = 0, total = 0;
    int32_t most = 0;
    for (int64_t i = 0; i < n; i++) {
        uint8_t v = frame[i];
        double l = a_lut[v] * lp[i];
        l = l + b_lut[v];
        lp[i] = l;
        double b = base[i];
        if (z) {
            float leak = z[i] * jitter;
            leak = 1.0f - leak;
            leak = rate[i] * leak;
            leak = leak * dt;
            leak = leak * pos[i];
            b = b - (double)leak;
        }
        double diff = l - b;
        double th_on = (double)pos[i], th_off = (double)neg[i];
        if (diff >= th_on) {
            int32_t c = floor_div_exact(diff, th_on);
            idx_on[n_on] = (int32_t)i;
            cnt_on[n_on++] = c;
            total += c;
            if (c > most) most = c;
            if (update_base) b = b + (double)((float)c * pos[i]);
        } else if (diff <= -th_off) {
            int32_t c = floor_div_exact(-diff, th_off);
            idx_off[n_off] = (int32_t)i;
            cnt_off[n_off++] = c;
            total += c;
            if (c > most) most = c;
            if (update_base) b = b - (double)((float)c * neg[i]);
        }
        base[i] = b;
    }
    stats[0] = n_on;
    stats[1] = n_off;
    stats[2] = most;
    stats[3] = total;
}

/* Events into `out` (EVENT_DTYPE records: t f8 at 0, x u2 at 8, y u2 at 10, p i1 at 12; 13 bytes):
   sub-step j holds the pixels with count > j, ON then OFF, each in ascending pixel order, at ts[j].
   `first` (n_steps + 1 int64) is scratch. */
void build_events(const int32_t *idx_on, const int32_t *cnt_on, int64_t n_on, const int32_t *idx_off,
                  const int32_t *cnt_off, int64_t n_off, const double *ts, int64_t n_steps, int64_t width,
                  uint8_t *out, int64_t *first) {
    memset(first, 0, (size_t)(n_steps + 1) * sizeof(int64_t));
    for (int64_t k = 0; k < n_on; k++) first[cnt_on[k]]++;  /* pixels with exactly c events */
    for (int64_t k = 0; k < n_off; k++) first[cnt_off[k]]++;
    /* step j has the pixels with count > j: N - (those with count <= j) */
    int64_t remaining = n_on + n_off, start = 0;
    for (int64_t j = 0; j < n_steps; j++) {
        int64_t exactly = first[j];  /* count == j: j = 0 never occurs */
        remaining -= exactly;
        first[j] = start;
        start += remaining;
    }
    for (int pass = 0; pass < 2; pass++) {
        const int32_t *idx = pass ? idx_off : idx_on, *cnt = pass ? cnt_off : cnt_on;
        int64_t m = pass ? n_off : n_on;
        int8_t p = pass ? -1 : 1;
        for (int64_t k = 0; k < m; k++) {
            uint16_t x = (uint16_t)(idx[k] % width), y = (uint16_t)(idx[k] / width);
            for (int32_t j = 0; j < cnt[k]; j++) {
                uint8_t *e = out + 13 * first[j]++;
                memcpy(e, &ts[j], 8);
                memcpy(e + 8, &x, 2);
                memcpy(e + 10, &y, 2);
                memcpy(e + 12, &p, 1);
            }
        }
    }
}

/* m rows of an event file as its HDF5 chunks hold them before deflate (pedsnn.events.io): the
   `events` dataset [t_us, x, y, p01] (uint32, little-endian) is chunked one column at a time, so
   `rows` holds 4 chunks of m values, column c at 4mc; `times` the m float64 times of `events_t`.
   No shuffle filter on either: deflate is faster on the plain values, which compress about as well.
   Rows n..m-1 (the edge chunk's padding) are zeros. Returns 0 if an event has a time outside
   0..max_t (or NaN) or a polarity other than +-1 (the caller names it). */
int column_chunk(const uint8_t *ev, int64_t n, int64_t m, double max_t, uint8_t *rows, uint8_t *times) {
    int ok = 1;
    uint32_t *col = (uint32_t *)rows;  /* numpy allocates it aligned */
    for (int c = 0; c < 4; c++) memset(col + c * m + n, 0, (size_t)(4 * (m - n)));
    memset(times + 8 * n, 0, (size_t)(8 * (m - n)));
    for (int64_t r = 0; r < n; r++) {
        const uint8_t *e = ev + 13 * r;
        double t;
        uint16_t x, y;
        int8_t p;
        memcpy(&t, e, 8);
        memcpy(&x, e + 8, 2);
        memcpy(&y, e + 10, 2);
        memcpy(&p, e + 12, 1);
        int good = (t >= 0.0) & (t <= max_t) & ((p == 1) | (p == -1));
        ok &= good;
        /* np.rint (ties to even) without a libm call: adding 2^52 rounds to an integer in the
           default rounding mode, exact for 0 <= v < 2^52 (v <= max_t * 1e6 < 2^33) */
        double v = t * 1e6, rounded = (v + 0x1p52) - 0x1p52;
        col[r] = good ? (uint32_t)rounded : 0;  /* (a bad time is refused, not converted) */
        col[m + r] = x;
        col[2 * m + r] = y;
        col[3 * m + r] = p > 0;
        memcpy(times + 8 * r, &t, 8);  /* little-endian hosts only (the caller checks) */
    }
    return ok;
}

/* Standard normals by Box-Muller from 64-bit random words (pedsnn.events.emulate.draw_normal_f32,
   whose NumPy twin performs the same float32 operations in the same order). Word i gives pair i:
   u = 1 - (low 32 bits >> 8) 2^-24 in (0, 1] and the angle 2π k 2^-24 from k = high 32 bits >> 8,
   split exactly into its quadrant (k's top 2 bits) and φ in [0, π/2). ln u, sin φ and cos φ are
   polynomials (`c`: ln's 5 coefficients, sin's 6, cos's 7, then ln 2, √2 and the φ scale), accurate
   to a few float32 ulps. z[i] = r sin(angle), z[m + i] = r cos(angle) with m = ceil(n / 2). */
static inline void box_muller(uint64_t w, const float *c, float *zs, float *zc) {
    uint32_t k1 = (uint32_t)w >> 8, k2 = (uint32_t)(w >> 32) >> 8;
    float u = 1.0f - (float)k1 * 0x1p-24f;
    uint32_t b;
    memcpy(&b, &u, 4);
    int32_t e = (int32_t)(b >> 23) - 127;
    uint32_t mb = (b & 0x7fffffu) | 0x3f800000u;
    float mm;
    memcpy(&mm, &mb, 4);
    int big = mm > c[19];
    mm = big ? mm * 0.5f : mm;
    e = big ? e + 1 : e;
    float s = (mm - 1.0f) / (mm + 1.0f), s2 = s * s;
    float p = c[0];
    for (int j = 1; j < 5; j++) p = p * s2 + c[j];
    float ln = (float)e * c[18] + (2.0f * s) * p;
    float r = sqrtf(-2.0f * ln);
    float phi = (float)(k2 & 0x3fffffu) * c[20], x2 = phi * phi;
    float sp = c[5], cp = c[11];
    for (int j = 6; j < 11; j++) sp = sp * x2 + c[j];
    for (int j = 12; j < 18; j++) cp = cp * x2 + c[j];
    float S = (sp * x2 + 1.0f) * phi, C = cp * x2 + 1.0f;
    uint32_t q = k2 >> 22;
    float sa = (q & 1) ? C : S, ca = (q & 1) ? S : C;
    *zs = r * ((q & 2) ? -sa : sa);
    *zc = r * (((q + 1) & 2) ? -ca : ca);
}

/* n words of NumPy's PCG64 (XSL-RR 128/64: numpy.random.PCG64.random_raw, word for word), from
   state[2] and inc[2] (high, low 64 bits); the state after the last word is written back to
   `state`. About 60 % of random_raw's time (no call through a function pointer per word). Returns
   0 where the compiler has no 128-bit integers (the caller then uses random_raw). */
int pcg64_words(uint64_t *state, const uint64_t *inc, int64_t n, uint64_t *out) {
#ifdef __SIZEOF_INT128__
    typedef unsigned __int128 u128;
    const u128 mult = ((u128)0x2360ED051FC65DA4ULL << 64) | 0x4385DF649FCCF645ULL;
    u128 s = ((u128)state[0] << 64) | state[1], add = ((u128)inc[0] << 64) | inc[1];
    for (int64_t k = 0; k < n; k++) {
        s = s * mult + add;
        uint64_t x = (uint64_t)(s >> 64) ^ (uint64_t)s;
        unsigned rot = (unsigned)(s >> 122);
        out[k] = (x >> rot) | (x << ((64 - rot) & 63));
    }
    state[0] = (uint64_t)(s >> 64);
    state[1] = (uint64_t)s;
    return 1;
#else
    (void)state; (void)inc; (void)n; (void)out;
    return 0;
#endif
}

void normal_from_bits(const uint64_t *bits, int64_t n, const float *c, float *z) {
    int64_t m = (n + 1) / 2;
    for (int64_t i = 0; i < n - m; i++) box_muller(bits[i], c, &z[i], &z[m + i]);
    if (n % 2) {
        float unused;
        box_muller(bits[m - 1], c, &z[m - 1], &unused);
    }
}
