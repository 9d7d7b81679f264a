/*
 * rig_agent: the rig side of labconsole's rig protocol, version 3 (docs/rig-protocol.md), for a
 * lab's real-time PC or microcontroller. C99, no heap, no I/O: the caller owns the socket, the
 * clock and the hardware, and calls three functions per control tick:
 *
 *   for each datagram received:   n = ra_receive(&agent, bytes, len, peer, reply);
 *                                 if (n) send reply[0..n) to that peer;
 *   once per tick:                ra_step(&agent, motor_at_link, &out);   (the drive)
 *                                 apply out.volts and out.brake to the hardware;
 *                                 n = ra_sensors_frame(&agent, &sensors, &out, frame, &peer);
 *                                 if (n) send frame[0..n) to that peer.
 *
 * The agent authenticates every datagram (HMAC-SHA-256, truncated to 16 bytes), opens one
 * session at a time with its own key, accepts commands only from the session's peer inside a
 * forward sequence window, and runs the drive state machine after CiA 402 with its own 50 ms
 * command timeout: it never enables without three consecutive ENABLE commands, and on a quick
 * stop or a timeout it stops on its own motor encoder (20 rad/s^2, 0.1 s at standstill, then
 * torque off and brake). It behaves as `labconsole emulate` does, which is the reference.
 */
#ifndef RIG_AGENT_H
#define RIG_AGENT_H

#include <stddef.h>
#include <stdint.h>

#define RA_VERSION 3
#define RA_HEADER_LEN 28
#define RA_TAG_LEN 16
#define RA_NONCE_LEN 16
#define RA_HELLO_LEN 60
#define RA_WELCOME_LEN 76
#define RA_COMMAND_LEN 68
#define RA_SENSORS_LEN 184
#define RA_HEARTBEAT_LEN 44
/* The largest datagram of the protocol; a receive buffer of RA_MAX_LEN + 1 tells a longer one. */
#define RA_MAX_LEN 184

/* Datagram kinds (header byte 5). */
enum { RA_COMMAND = 1, RA_SENSORS = 2, RA_HEARTBEAT = 3, RA_HELLO = 4, RA_WELCOME = 5 };
/* Rigs (header byte 6). */
enum { RA_RIG_MAPAMAN = 1, RA_RIG_RRR3 = 2 };

/* The control word's bits (a command's header flags). */
#define RA_CW_HOLD 1u
#define RA_CW_QUICK_STOP 2u
#define RA_CW_DISABLE 4u
#define RA_CW_ENABLE 8u
#define RA_CW_FAULT_RESET 16u

/* Sensors flags bit 0: the drive applies voltages of its own, not the console's. */
#define RA_FLAG_RIG_HOLDING 1u
/* Heartbeat flags bit 0: the rig serves another console. */
#define RA_FLAG_BUSY 1u

/* Sensors `present` bits. */
#define RA_HAS_ROCKER 1u
#define RA_HAS_STRUT 2u
#define RA_HAS_IMU 4u
#define RA_HAS_TABLET 8u

/* The drive's states, in CiA 402's order (the byte on the wire). */
typedef enum {
    RA_NOT_READY = 0,
    RA_SWITCH_ON_DISABLED = 1,
    RA_READY_TO_SWITCH_ON = 2,
    RA_SWITCHED_ON = 3,
    RA_OPERATION_ENABLED = 4,
    RA_QUICK_STOP_ACTIVE = 5,
    RA_FAULT_REACTION_ACTIVE = 6,
    RA_FAULT = 7
} ra_state;

/* Drive fault codes (0: none). */
#define RA_FAULT_COMMAND_TIMEOUT 1u

/* How long a command stays valid, s; the quick stop's deceleration, rad/s^2; its hold at
 * standstill, s; the joint rate the stop starts from at most, rad/s. */
#define RA_COMMAND_TIMEOUT_S 0.05
#define RA_QUICK_STOP_DECEL 20.0
#define RA_QUICK_STOP_SETTLE_S 0.1
#define RA_JOINT_RATE 3.0

/* SHA-256 and HMAC-SHA-256 (FIPS 180-4, RFC 2104). */
typedef struct {
    uint32_t h[8];
    uint64_t bytes;
    uint8_t block[64];
    size_t fill;
} ra_sha256;

typedef struct {
    ra_sha256 inner; /* the hash state after the key's inner pad */
    ra_sha256 outer; /* and after its outer pad */
} ra_hmac;

void ra_sha256_init(ra_sha256 *s);
void ra_sha256_update(ra_sha256 *s, const uint8_t *d, size_t n);
void ra_sha256_final(ra_sha256 *s, uint8_t out[32]);
void ra_hmac_init(ra_hmac *m, const uint8_t *key, size_t n);
/* HMAC over the concatenation of `parts` (n_parts pointers with their lengths). */
void ra_hmac_parts(const ra_hmac *m, const uint8_t *const *parts, const size_t *lens,
                   size_t n_parts, uint8_t out[32]);

/* One tick of sensing, at the link: angles in rad, lengths in m, times in s (the rig's clock). */
typedef struct {
    double t;          /* the frame's sensor time, s: finite and advancing */
    double motor[3];   /* motor encoders expressed at the link (motor angle / gear ratio) */
    double rocker[3];  /* MaPaMan-I rocker encoders; NaN if absent */
    double strut[3];   /* MaPaMan-I strut encoders; NaN if absent */
    double imu[3];     /* IMU roll, pitch, yaw (ZYX); 0 if absent */
    double imu_t;      /* the IMU sample's time; 0 if absent */
    double tablet[2];  /* 3-RRR tablet x, y of the platform centroid; 0 if absent */
    double tablet_t;   /* the tablet sample's time; 0 if absent */
    uint32_t imu_seq;  /* a new number for each new IMU sample */
    uint32_t tablet_seq;
    uint8_t present;   /* RA_HAS_* */
    uint16_t missing;  /* bit 3*s + j: sensor s (motor 0, rocker 1, strut 2), joint j unread */
} ra_sensors;

/* What the drive applies this tick. */
typedef struct {
    double volts[3];
    int brake; /* 1: torque off, brake applied */
    int own;   /* 1: the drive's own voltages (hold, quick stop) or none, not the console's */
} ra_output;

/* The drive (docs/rig-protocol.md, "The drive"). */
typedef struct {
    ra_state state;
    uint8_t fault;
    uint8_t word;
    double volts[3];
    double dt;
    uint64_t silent, timeout_ticks;
    int has_prev;
    double prev_motor[3];
    /* the quick stop's profile: position, velocity, time at standstill */
    int stopping;
    double stop_pos[3], stop_vel[3], stop_still;
    /* the drive's own position hold on its motor encoder */
    int hold_at_set, hold_prev_set;
    double hold_at[3], hold_prev[3], hold_integral[3];
} ra_drive;

void ra_drive_init(ra_drive *d, double dt);
void ra_drive_command(ra_drive *d, uint8_t word, const double volts[3]);
void ra_drive_step(ra_drive *d, const double motor[3], ra_output *out);

/* What the agent has counted. */
typedef struct {
    uint64_t ticks, commands, rejected, foreign, sessions;
} ra_stats;

typedef struct {
    uint8_t rig;
    ra_hmac key;
    uint8_t seed[32];
    uint64_t nonces;
    uint32_t boot, seq;
    uint64_t tick, timeout_ticks, heartbeat_ticks;
    int heartbeat_sent;
    uint64_t last_heartbeat;
    /* the session */
    int session;
    uint64_t peer;
    uint8_t console_nonce[RA_NONCE_LEN], rig_nonce[RA_NONCE_LEN];
    ra_hmac session_key;
    int rx_any;
    uint32_t rx_last;
    uint64_t last_heard;
    ra_drive drive;
    ra_stats stats;
} ra_agent;

/*
 * Starts an agent for `rig` at `rate_hz` ticks a second, with the shared key (16 to 64 bytes),
 * 32 bytes of the OS's randomness (`seed`: the nonces are drawn from it) and a boot id that is
 * new at every start. Returns 0, or -1 for a bad rig, key length or rate.
 */
int ra_init(ra_agent *a, uint8_t rig, const uint8_t *key, size_t key_len, const uint8_t seed[32],
            uint32_t boot, double rate_hz);
/*
 * One datagram from `peer` (an opaque id of the sender's address: the agent only compares it).
 * Returns the length of an answer to send back to that peer (a Welcome or a Heartbeat) written
 * to `reply`, or 0.
 */
size_t ra_receive(ra_agent *a, const uint8_t *d, size_t n, uint64_t peer,
                  uint8_t reply[RA_MAX_LEN]);
/* The drive's tick, from the motor encoders at the link: what to apply. Ends the tick. */
void ra_step(ra_agent *a, const double motor[3], ra_output *out);
/* This tick's Sensors frame for the session's peer (`*peer`), or 0 without a session. */
size_t ra_sensors_frame(ra_agent *a, const ra_sensors *s, const ra_output *o,
                        uint8_t frame[RA_MAX_LEN], uint64_t *peer);
/*
 * A key file's text: 32 to 128 hexadecimal digits, an even number, white space around them
 * ignored. Returns the key's length in bytes, or 0 for a text that is not such a key.
 */
size_t ra_parse_key(const char *text, size_t n, uint8_t key[64]);

#endif
