/* rig_agent.c: see rig_agent.h. C99, no heap, no I/O. */
#include "rig_agent.h"

#include <math.h>
#include <string.h>

/* ---- SHA-256 (FIPS 180-4) ---- */

static const uint32_t K256[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
    0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
    0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
    0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
    0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
    0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
    0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
    0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
    0xc67178f2};

static uint32_t rotr(uint32_t x, unsigned n) { return (x >> n) | (x << (32u - n)); }

static void sha256_block(ra_sha256 *s, const uint8_t *p) {
    uint32_t w[64], v[8], t1, t2;
    unsigned i;
    for (i = 0; i < 16; i++)
        w[i] = (uint32_t)p[4 * i] << 24 | (uint32_t)p[4 * i + 1] << 16 |
               (uint32_t)p[4 * i + 2] << 8 | (uint32_t)p[4 * i + 3];
    for (i = 16; i < 64; i++) {
        uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
        uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    memcpy(v, s->h, sizeof v);
    for (i = 0; i < 64; i++) {
        uint32_t e = v[4], a = v[0];
        uint32_t ch = (e & v[5]) ^ (~e & v[6]);
        uint32_t maj = (a & v[1]) ^ (a & v[2]) ^ (v[1] & v[2]);
        t1 = v[7] + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ch + K256[i] + w[i];
        t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + maj;
        memmove(v + 1, v, 7 * sizeof v[0]);
        v[4] += t1;
        v[0] = t1 + t2;
    }
    for (i = 0; i < 8; i++) s->h[i] += v[i];
}

void ra_sha256_init(ra_sha256 *s) {
    static const uint32_t h0[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                                   0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
    memcpy(s->h, h0, sizeof h0);
    s->bytes = 0;
    s->fill = 0;
}

void ra_sha256_update(ra_sha256 *s, const uint8_t *d, size_t n) {
    s->bytes += n;
    while (n > 0) {
        size_t take = 64 - s->fill < n ? 64 - s->fill : n;
        memcpy(s->block + s->fill, d, take);
        s->fill += take;
        d += take;
        n -= take;
        if (s->fill == 64) {
            sha256_block(s, s->block);
            s->fill = 0;
        }
    }
}

void ra_sha256_final(ra_sha256 *s, uint8_t out[32]) {
    uint64_t bits = s->bytes * 8;
    uint8_t pad = 0x80, zero = 0, len[8];
    unsigned i;
    ra_sha256_update(s, &pad, 1);
    while (s->fill != 56) ra_sha256_update(s, &zero, 1);
    for (i = 0; i < 8; i++) len[i] = (uint8_t)(bits >> (56 - 8 * i));
    ra_sha256_update(s, len, 8);
    for (i = 0; i < 32; i++) out[i] = (uint8_t)(s->h[i / 4] >> (24 - 8 * (i % 4)));
}

void ra_hmac_init(ra_hmac *m, const uint8_t *key, size_t n) {
    uint8_t k[64], pad[64];
    unsigned i;
    memset(k, 0, sizeof k);
    if (n > 64) {
        ra_sha256 s;
        ra_sha256_init(&s);
        ra_sha256_update(&s, key, n);
        ra_sha256_final(&s, k);
    } else {
        memcpy(k, key, n);
    }
    for (i = 0; i < 64; i++) pad[i] = k[i] ^ 0x36;
    ra_sha256_init(&m->inner);
    ra_sha256_update(&m->inner, pad, 64);
    for (i = 0; i < 64; i++) pad[i] = k[i] ^ 0x5c;
    ra_sha256_init(&m->outer);
    ra_sha256_update(&m->outer, pad, 64);
}

void ra_hmac_parts(const ra_hmac *m, const uint8_t *const *parts, const size_t *lens,
                   size_t n_parts, uint8_t out[32]) {
    ra_sha256 s = m->inner;
    uint8_t inner[32];
    size_t i;
    for (i = 0; i < n_parts; i++) ra_sha256_update(&s, parts[i], lens[i]);
    ra_sha256_final(&s, inner);
    s = m->outer;
    ra_sha256_update(&s, inner, 32);
    ra_sha256_final(&s, out);
}

/* ---- little-endian fields ---- */

static void put_u32(uint8_t *p, uint32_t v) {
    unsigned i;
    for (i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static void put_u64(uint8_t *p, uint64_t v) {
    unsigned i;
    for (i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static uint32_t get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static uint64_t get_u64(const uint8_t *p) { return (uint64_t)get_u32(p) | (uint64_t)get_u32(p + 4) << 32; }
static void put_f64(uint8_t *p, double x) {
    uint64_t v;
    memcpy(&v, &x, 8);
    put_u64(p, v);
}
static double get_f64(const uint8_t *p) {
    uint64_t v = get_u64(p);
    double x;
    memcpy(&x, &v, 8);
    return x;
}

/* ---- tags ---- */

static void seal(const ra_hmac *m, uint8_t *buf, size_t n) {
    const uint8_t *parts[1];
    size_t lens[1];
    uint8_t d[32];
    parts[0] = buf;
    lens[0] = n - RA_TAG_LEN;
    ra_hmac_parts(m, parts, lens, 1, d);
    memcpy(buf + n - RA_TAG_LEN, d, RA_TAG_LEN);
}

/* Compares the tag in constant time. */
static int verify(const ra_hmac *m, const uint8_t *buf, size_t n) {
    const uint8_t *parts[1];
    size_t lens[1];
    uint8_t d[32], diff = 0;
    unsigned i;
    if (n < RA_HEADER_LEN + RA_TAG_LEN) return 0;
    parts[0] = buf;
    lens[0] = n - RA_TAG_LEN;
    ra_hmac_parts(m, parts, lens, 1, d);
    for (i = 0; i < RA_TAG_LEN; i++) diff |= (uint8_t)(d[i] ^ buf[n - RA_TAG_LEN + i]);
    return diff == 0;
}

static void header(uint8_t *b, uint8_t kind, uint8_t rig, uint8_t flags, uint32_t seq, uint32_t ack,
                   uint64_t t_us, uint32_t boot) {
    memcpy(b, "LCRG", 4);
    b[4] = RA_VERSION;
    b[5] = kind;
    b[6] = rig;
    b[7] = flags;
    put_u32(b + 8, seq);
    put_u32(b + 12, ack);
    put_u64(b + 16, t_us);
    put_u32(b + 24, boot);
}

/* ---- the drive ---- */

#define HOLD_KP 70.0
#define HOLD_KI 700.0
#define HOLD_KD 0.1
#define HOLD_I_MAX 6.0

static int all_finite(const double *x, unsigned n) {
    unsigned i;
    for (i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

void ra_drive_init(ra_drive *d, double dt) {
    memset(d, 0, sizeof *d);
    d->state = RA_SWITCH_ON_DISABLED;
    d->word = RA_CW_DISABLE;
    d->dt = dt;
    d->timeout_ticks = (uint64_t)(RA_COMMAND_TIMEOUT_S / dt + 0.5);
    if (d->timeout_ticks < 1) d->timeout_ticks = 1;
}

static void enter(ra_drive *d, ra_state next) {
    if (next == d->state) return;
    d->state = next;
    d->stopping = 0;
    d->hold_at_set = 0;
    d->hold_prev_set = 0;
    memset(d->hold_integral, 0, sizeof d->hold_integral);
}

void ra_drive_command(ra_drive *d, uint8_t w, const double volts[3]) {
    ra_state s = d->state, next = s;
    d->silent = 0;
    d->word = w;
    memcpy(d->volts, volts, sizeof d->volts);
    if (s == RA_FAULT && (w & RA_CW_FAULT_RESET)) {
        d->fault = 0;
        next = RA_SWITCH_ON_DISABLED;
    } else if (s == RA_FAULT || s == RA_FAULT_REACTION_ACTIVE) {
        next = s;
    } else if (w & RA_CW_DISABLE) {
        next = RA_SWITCH_ON_DISABLED;
    } else if (s == RA_OPERATION_ENABLED && (w & RA_CW_QUICK_STOP)) {
        next = RA_QUICK_STOP_ACTIVE;
    } else if (s == RA_QUICK_STOP_ACTIVE) {
        next = s;
    } else if ((s == RA_NOT_READY || s == RA_SWITCH_ON_DISABLED) && (w & RA_CW_ENABLE)) {
        next = RA_READY_TO_SWITCH_ON;
    } else if (s == RA_READY_TO_SWITCH_ON && (w & RA_CW_ENABLE)) {
        next = RA_SWITCHED_ON;
    } else if (s == RA_SWITCHED_ON && (w & RA_CW_ENABLE)) {
        next = RA_OPERATION_ENABLED;
    } else if (s == RA_READY_TO_SWITCH_ON || s == RA_SWITCHED_ON) {
        next = RA_SWITCH_ON_DISABLED; /* enabling is three consecutive steps */
    }
    enter(d, next);
}

/* The drive's own PI-D hold at `hold_at` on its motor encoder. */
static void hold_volts(ra_drive *d, const double motor[3], double volts[3]) {
    unsigned k;
    if (!d->hold_at_set) {
        memcpy(d->hold_at, motor, sizeof d->hold_at);
        memset(d->hold_integral, 0, sizeof d->hold_integral);
        d->hold_at_set = 1;
    }
    if (!d->hold_prev_set) memcpy(d->hold_prev, motor, sizeof d->hold_prev);
    for (k = 0; k < 3; k++) {
        double e = d->hold_at[k] - motor[k];
        double i = d->hold_integral[k] + HOLD_KI * e * d->dt;
        d->hold_integral[k] = i > HOLD_I_MAX ? HOLD_I_MAX : (i < -HOLD_I_MAX ? -HOLD_I_MAX : i);
        volts[k] = HOLD_KP * e + d->hold_integral[k] - HOLD_KD * (motor[k] - d->hold_prev[k]) / d->dt;
    }
    memcpy(d->hold_prev, motor, sizeof d->hold_prev);
    d->hold_prev_set = 1;
}

/* One tick of the quick stop's profile; 0 when it is over (torque off, brake). */
static int quick_stop(ra_drive *d, const double motor[3], const double rate[3], double volts[3]) {
    double dv = RA_QUICK_STOP_DECEL * d->dt;
    int moving = 0;
    unsigned k;
    if (!all_finite(motor, 3)) return 0;
    if (!d->stopping) {
        for (k = 0; k < 3; k++) {
            double r = rate[k];
            d->stop_pos[k] = motor[k];
            d->stop_vel[k] = r > RA_JOINT_RATE ? RA_JOINT_RATE : (r < -RA_JOINT_RATE ? -RA_JOINT_RATE : r);
        }
        d->stop_still = 0.0;
        d->stopping = 1;
    }
    for (k = 0; k < 3; k++) {
        double v = d->stop_vel[k];
        double nv = fabs(v) <= dv ? 0.0 : v - (v > 0 ? dv : -dv);
        d->stop_pos[k] += 0.5 * (v + nv) * d->dt;
        d->stop_vel[k] = nv;
        moving |= nv != 0.0;
    }
    if (!moving) d->stop_still += d->dt;
    if (d->stop_still > RA_QUICK_STOP_SETTLE_S) return 0;
    if (!d->hold_at_set) memset(d->hold_integral, 0, sizeof d->hold_integral);
    memcpy(d->hold_at, d->stop_pos, sizeof d->hold_at);
    d->hold_at_set = 1;
    hold_volts(d, motor, volts);
    return 1;
}

void ra_drive_step(ra_drive *d, const double motor[3], ra_output *out) {
    double rate[3] = {0, 0, 0};
    unsigned k;
    if (d->has_prev && all_finite(motor, 3) && all_finite(d->prev_motor, 3))
        for (k = 0; k < 3; k++) rate[k] = (motor[k] - d->prev_motor[k]) / d->dt;
    memcpy(d->prev_motor, motor, sizeof d->prev_motor);
    d->has_prev = 1;
    if (d->silent < UINT64_MAX) d->silent++;
    if (d->silent > d->timeout_ticks) {
        if (d->state == RA_OPERATION_ENABLED) {
            d->fault = RA_FAULT_COMMAND_TIMEOUT;
            enter(d, RA_FAULT_REACTION_ACTIVE);
        } else if (d->state == RA_READY_TO_SWITCH_ON || d->state == RA_SWITCHED_ON) {
            enter(d, RA_SWITCH_ON_DISABLED);
        }
    }
    memset(out->volts, 0, sizeof out->volts);
    out->brake = 1;
    out->own = 1;
    if (d->state == RA_OPERATION_ENABLED) {
        /* Until the console's first voltages after the enable (it still sends ENABLE), under
         * HOLD, or with non-finite voltages, the drive holds where it is. */
        int own = (d->word & (RA_CW_HOLD | RA_CW_ENABLE)) != 0 || !all_finite(d->volts, 3);
        out->brake = 0;
        if (own) {
            hold_volts(d, motor, out->volts);
        } else {
            d->hold_at_set = 0;
            memcpy(d->hold_prev, motor, sizeof d->hold_prev);
            d->hold_prev_set = 1;
            memcpy(out->volts, d->volts, sizeof out->volts);
            out->own = 0;
        }
    } else if (d->state == RA_QUICK_STOP_ACTIVE || d->state == RA_FAULT_REACTION_ACTIVE) {
        if (quick_stop(d, motor, rate, out->volts)) {
            out->brake = 0;
        } else {
            enter(d, d->state == RA_FAULT_REACTION_ACTIVE ? RA_FAULT : RA_SWITCH_ON_DISABLED);
            memset(out->volts, 0, sizeof out->volts);
        }
    }
}

/* ---- the agent ---- */

static void digest(const ra_hmac *m, const uint8_t *const *parts, const size_t *lens, size_t n,
                   uint8_t out[32]) {
    ra_hmac_parts(m, parts, lens, n, out);
}

int ra_init(ra_agent *a, uint8_t rig, const uint8_t *key, size_t key_len, const uint8_t seed[32],
            uint32_t boot, double rate_hz) {
    double dt;
    if ((rig != RA_RIG_MAPAMAN && rig != RA_RIG_RRR3) || key_len < 16 || key_len > 64 ||
        !(rate_hz >= 10.0 && rate_hz <= 10000.0))
        return -1;
    dt = 1.0 / rate_hz;
    memset(a, 0, sizeof *a);
    a->rig = rig;
    ra_hmac_init(&a->key, key, key_len);
    memcpy(a->seed, seed, 32);
    a->boot = boot;
    a->timeout_ticks = (uint64_t)(RA_COMMAND_TIMEOUT_S / dt + 0.5);
    if (a->timeout_ticks < 1) a->timeout_ticks = 1;
    a->heartbeat_ticks = (uint64_t)ceil(0.1 / dt);
    ra_drive_init(&a->drive, dt);
    return 0;
}

static size_t heartbeat(ra_agent *a, int always, uint8_t flags, uint32_t ack, uint8_t *out) {
    if (!always && a->heartbeat_sent && a->tick - a->last_heartbeat < a->heartbeat_ticks) return 0;
    a->heartbeat_sent = 1;
    a->last_heartbeat = a->tick;
    header(out, RA_HEARTBEAT, a->rig, flags, 0, ack, 0, a->boot);
    seal(&a->key, out, RA_HEARTBEAT_LEN);
    return RA_HEARTBEAT_LEN;
}

static size_t hello(ra_agent *a, const uint8_t *d, uint64_t peer, uint8_t *out) {
    const uint8_t *nonce = d + RA_HEADER_LEN;
    uint32_t seq = get_u32(d + 8);
    if (a->session && a->peer == peer && memcmp(a->console_nonce, nonce, RA_NONCE_LEN) == 0) {
        a->last_heard = a->tick; /* a repeated hello of this session: the same welcome */
    } else if (a->session && a->peer != peer && a->tick - a->last_heard <= a->timeout_ticks) {
        a->stats.foreign++;
        return heartbeat(a, 1, RA_FLAG_BUSY, seq, out);
    } else {
        static const uint8_t label[] = "labconsole rig session";
        uint8_t ctr[8], dg[32];
        const uint8_t *np[3];
        size_t nl[3];
        a->nonces++;
        put_u64(ctr, a->nonces);
        np[0] = (const uint8_t *)"nonce";
        nl[0] = 5;
        np[1] = a->seed;
        nl[1] = 32;
        np[2] = ctr;
        nl[2] = 8;
        digest(&a->key, np, nl, 3, dg);
        memcpy(a->rig_nonce, dg, RA_NONCE_LEN);
        memcpy(a->console_nonce, nonce, RA_NONCE_LEN);
        np[0] = label;
        nl[0] = sizeof label - 1;
        np[1] = a->console_nonce;
        nl[1] = RA_NONCE_LEN;
        np[2] = a->rig_nonce;
        nl[2] = RA_NONCE_LEN;
        digest(&a->key, np, nl, 3, dg);
        ra_hmac_init(&a->session_key, dg, 32);
        a->session = 1;
        a->peer = peer;
        a->rx_any = 0;
        a->last_heard = a->tick;
        a->stats.sessions++;
    }
    header(out, RA_WELCOME, a->rig, 0, 0, seq, 0, a->boot);
    memcpy(out + RA_HEADER_LEN, a->rig_nonce, RA_NONCE_LEN);
    memcpy(out + RA_HEADER_LEN + RA_NONCE_LEN, a->console_nonce, RA_NONCE_LEN);
    seal(&a->key, out, RA_WELCOME_LEN);
    return RA_WELCOME_LEN;
}

/* The forward window: a wrapping difference in 1..=256 after the last accepted. */
static int accept_seq(ra_agent *a, uint32_t seq) {
    uint32_t diff = seq - a->rx_last;
    if (a->rx_any && (diff == 0 || diff > 256)) return 0;
    a->rx_any = 1;
    a->rx_last = seq;
    return 1;
}

static size_t command(ra_agent *a, const uint8_t *d, size_t n, uint64_t peer, uint8_t *out) {
    double volts[3];
    unsigned k;
    if (!a->session) {
        a->stats.rejected++;
        return heartbeat(a, 0, 0, get_u32(d + 8), out);
    }
    if (a->peer != peer) {
        a->stats.foreign++;
        return 0;
    }
    if (d[6] != a->rig || !verify(&a->session_key, d, n)) {
        a->stats.rejected++;
        return 0;
    }
    a->last_heard = a->tick;
    if (accept_seq(a, get_u32(d + 8))) {
        a->stats.commands++;
        for (k = 0; k < 3; k++) volts[k] = get_f64(d + RA_HEADER_LEN + 8 * k);
        ra_drive_command(&a->drive, d[7], volts);
    }
    return 0;
}

size_t ra_receive(ra_agent *a, const uint8_t *d, size_t n, uint64_t peer, uint8_t reply[RA_MAX_LEN]) {
    size_t want;
    if (n < RA_HEADER_LEN || memcmp(d, "LCRG", 4) != 0) {
        a->stats.rejected++;
        return 0;
    }
    if (d[4] != RA_VERSION) {
        a->stats.rejected++;
        return heartbeat(a, 0, 0, 0, reply);
    }
    if (d[6] != RA_RIG_MAPAMAN && d[6] != RA_RIG_RRR3) {
        a->stats.rejected++;
        return 0;
    }
    switch (d[5]) {
    case RA_COMMAND: want = RA_COMMAND_LEN; break;
    case RA_SENSORS: want = RA_SENSORS_LEN; break;
    case RA_HEARTBEAT: want = RA_HEARTBEAT_LEN; break;
    case RA_HELLO: want = RA_HELLO_LEN; break;
    case RA_WELCOME: want = RA_WELCOME_LEN; break;
    default: a->stats.rejected++; return 0;
    }
    if (n != want) {
        a->stats.rejected++;
        return 0;
    }
    if (d[5] == RA_HELLO && verify(&a->key, d, n)) {
        if (d[6] == a->rig) return hello(a, d, peer, reply);
        a->stats.rejected++;
        return heartbeat(a, 1, 0, get_u32(d + 8), reply);
    }
    if (d[5] == RA_COMMAND) return command(a, d, n, peer, reply);
    a->stats.rejected++;
    return 0;
}

void ra_step(ra_agent *a, const double motor[3], ra_output *out) {
    ra_drive_step(&a->drive, motor, out);
    a->stats.ticks++;
    a->tick++;
}

size_t ra_sensors_frame(ra_agent *a, const ra_sensors *s, const ra_output *o,
                        uint8_t f[RA_MAX_LEN], uint64_t *peer) {
    unsigned k;
    uint8_t fault = a->drive.fault;
    double t_us = s->t * 1e6;
    if (!a->session) return 0;
    a->seq++;
    header(f, RA_SENSORS, a->rig, o->own ? RA_FLAG_RIG_HOLDING : 0, a->seq,
           a->rx_any ? a->rx_last : 0, t_us > 0 ? (uint64_t)(t_us + 0.5) : 0, a->boot);
    f[28] = s->present;
    f[29] = (uint8_t)a->drive.state;
    f[30] = (uint8_t)(s->missing & 0xff);
    f[31] = (uint8_t)(((s->missing >> 8) & 1u) | (uint8_t)(fault << 1));
    put_u32(f + 32, s->imu_seq);
    put_u32(f + 36, s->tablet_seq);
    for (k = 0; k < 3; k++) {
        put_f64(f + 40 + 8 * k, s->motor[k]);
        put_f64(f + 64 + 8 * k, s->rocker[k]);
        put_f64(f + 88 + 8 * k, s->strut[k]);
        put_f64(f + 112 + 8 * k, s->imu[k]);
    }
    put_f64(f + 136, s->imu_t);
    put_f64(f + 144, s->tablet[0]);
    put_f64(f + 152, s->tablet[1]);
    put_f64(f + 160, s->tablet_t);
    seal(&a->session_key, f, RA_SENSORS_LEN);
    *peer = a->peer;
    return RA_SENSORS_LEN;
}

static int hex_digit(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static int space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }

size_t ra_parse_key(const char *text, size_t n, uint8_t key[64]) {
    size_t b = 0, e = n, i, digits;
    while (b < e && space(text[b])) b++;
    while (e > b && space(text[e - 1])) e--;
    digits = e - b;
    if (digits < 32 || digits > 128 || digits % 2 != 0) return 0;
    for (i = 0; i < digits; i += 2) {
        int hi = hex_digit(text[b + i]), lo = hex_digit(text[b + i + 1]);
        if (hi < 0 || lo < 0) return 0;
        key[i / 2] = (uint8_t)(hi << 4 | lo);
    }
    return digits / 2;
}
