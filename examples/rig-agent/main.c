/*
 * An example rig agent: rig_agent.c over a POSIX UDP socket at 1 kHz, in front of a stand-in
 * for a lab's hardware, a planar 3-RRR with decoupled geared joints (the RE 25 drive model of
 * labconsole's twin, no backlash, no coupling through the platform) and a digitiser tablet
 * read from the exact forward kinematics at 100 Hz. A lab replaces hw_sense() and hw_apply()
 * with its own I/O; everything else stays.
 *
 *   rig-agent --listen 127.0.0.1:9750 --rig-key-file rig.key
 *
 * Exit codes: 0 on SIGINT/SIGTERM, 1 when the socket fails, 2 for a bad command line or key.
 */
#define _POSIX_C_SOURCE 200809L
#include "rig_agent.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

/* ---- the stand-in hardware: a 3-RRR (labconsole's MODELS.md §3 geometry) ---- */

#define GEAR 66.0
#define ETA 0.70
#define KT 23.4e-3
#define RES 2.18
#define JM 1.11e-6
#define JL 3e-3
#define BL 1e-3
#define TAU_C 0.02
#define V_MAX 12.0
#define SUBSTEPS 10
#define PI 3.14159265358979323846

static const double BETA[3] = {-150.0, -30.0, 90.0};
static const double LINK = 0.22, PASSIVE = 0.17;
static double base_xy[3][2], p_radius;

typedef struct {
    double theta[3], omega[3];
    double pose[3]; /* x, y, alpha of the platform */
    double t;
    uint32_t tablet_seq;
    double tablet[2], tablet_t;
} plant;

static void geometry(void) {
    unsigned i;
    double rb = 0.50 / sqrt(3.0);
    p_radius = 0.125 / sqrt(3.0);
    for (i = 0; i < 3; i++) {
        double b = BETA[i] * PI / 180.0;
        base_xy[i][0] = rb * cos(b);
        base_xy[i][1] = rb * sin(b);
    }
}

/* Inverse kinematics in the working mode (+,+,+); 0 if unreachable. */
static int ik(const double x[3], double theta[3]) {
    unsigned i;
    for (i = 0; i < 3; i++) {
        double a = x[2] + BETA[i] * PI / 180.0;
        double dx = base_xy[i][0] - (x[0] + p_radius * cos(a));
        double dy = base_xy[i][1] - (x[1] + p_radius * sin(a));
        double A = 2 * LINK * dx, B = 2 * LINK * dy;
        double C = dx * dx + dy * dy + LINK * LINK - PASSIVE * PASSIVE;
        double k = -C / hypot(A, B);
        if (!(fabs(k) <= 1.0)) return 0;
        theta[i] = atan2(B, A) + acos(k);
        theta[i] = fmod(theta[i] + 3 * PI, 2 * PI) - PI;
    }
    return 1;
}

/* Forward kinematics by Newton's method from the last pose: the loop closures
 * |elbow_i - vertex_i|^2 = r^2. */
static void fk(plant *p) {
    unsigned it, i;
    for (it = 0; it < 20; it++) {
        double J[3][3], r[3], det, dx[3], m[3][3], worst = 0;
        unsigned c;
        for (i = 0; i < 3; i++) {
            double a = p->pose[2] + BETA[i] * PI / 180.0;
            double ex = base_xy[i][0] + LINK * cos(p->theta[i]);
            double ey = base_xy[i][1] + LINK * sin(p->theta[i]);
            double vx = p->pose[0] + p_radius * cos(a), vy = p->pose[1] + p_radius * sin(a);
            double gx = vx - ex, gy = vy - ey;
            r[i] = gx * gx + gy * gy - PASSIVE * PASSIVE;
            J[i][0] = 2 * gx;
            J[i][1] = 2 * gy;
            J[i][2] = 2 * (gx * -p_radius * sin(a) + gy * p_radius * cos(a));
            if (fabs(r[i]) > worst) worst = fabs(r[i]);
        }
        if (worst < 1e-14) return;
        det = J[0][0] * (J[1][1] * J[2][2] - J[1][2] * J[2][1]) -
              J[0][1] * (J[1][0] * J[2][2] - J[1][2] * J[2][0]) +
              J[0][2] * (J[1][0] * J[2][1] - J[1][1] * J[2][0]);
        if (fabs(det) < 1e-12) return;
        for (c = 0; c < 3; c++) { /* Cramer's rule: column c replaced by r */
            memcpy(m, J, sizeof m);
            for (i = 0; i < 3; i++) m[i][c] = r[i];
            dx[c] = (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) -
                     m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0]) +
                     m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])) / det;
        }
        for (i = 0; i < 3; i++) p->pose[i] -= dx[i];
    }
}

static void plant_init(plant *p) {
    double home[3] = {0, 0, 0};
    memset(p, 0, sizeof *p);
    memcpy(p->pose, home, sizeof home);
    ik(home, p->theta);
}

/* One control period of the joints under `volts` (brake: held still). */
static void hw_apply(plant *p, const ra_output *o, double dt) {
    double h = dt / SUBSTEPS, J = JM * GEAR * GEAR + JL;
    unsigned s, k;
    for (s = 0; s < SUBSTEPS; s++)
        for (k = 0; k < 3; k++) {
            double u = o->volts[k] > V_MAX ? V_MAX : (o->volts[k] < -V_MAX ? -V_MAX : o->volts[k]);
            double w = p->omega[k], tau;
            if (o->brake || !isfinite(u)) {
                p->omega[k] = 0;
                continue;
            }
            tau = GEAR * ETA * KT * (u - KT * GEAR * w) / RES - BL * w - TAU_C * tanh(w / 0.02);
            p->omega[k] = w + h * tau / J;
            p->theta[k] += h * p->omega[k];
        }
    p->t += dt;
    fk(p);
}

/* This tick's readings: motor encoders at the link, the tablet's latest 100 Hz sample. */
static void hw_sense(plant *p, ra_sensors *s) {
    memset(s, 0, sizeof *s);
    if (p->t - p->tablet_t >= 0.01 - 1e-9 || p->tablet_seq == 0) {
        p->tablet[0] = p->pose[0];
        p->tablet[1] = p->pose[1];
        p->tablet_t = p->t;
        p->tablet_seq++;
    }
    s->t = p->t;
    memcpy(s->motor, p->theta, sizeof s->motor);
    s->rocker[0] = s->rocker[1] = s->rocker[2] = NAN;
    s->strut[0] = s->strut[1] = s->strut[2] = NAN;
    s->tablet[0] = p->tablet[0];
    s->tablet[1] = p->tablet[1];
    s->tablet_t = p->tablet_t;
    s->tablet_seq = p->tablet_seq;
    s->present = RA_HAS_TABLET;
}

/* ---- the program ---- */

static volatile sig_atomic_t stop;
static void on_signal(int sig) { (void)sig; stop = 1; }

static int usage(const char *why) {
    fprintf(stderr, "rig-agent: %s\nusage: rig-agent [--listen HOST:PORT] --rig-key-file FILE\n", why);
    return 2;
}

static int read_key(const char *path, uint8_t key[64], size_t *len) {
    char text[260];
    struct stat st;
    ssize_t n;
    int fd = open(path, O_RDONLY);
    if (fd < 0 || fstat(fd, &st) != 0) {
        fprintf(stderr, "rig-agent: --rig-key-file %s: cannot read it: %s\n", path, strerror(errno));
        if (fd >= 0) close(fd);
        return 2;
    }
    if (st.st_mode & 077) {
        fprintf(stderr, "rig-agent: --rig-key-file %s: its group or others may read it (chmod 600 %s)\n", path, path);
        close(fd);
        return 2;
    }
    n = read(fd, text, sizeof text);
    close(fd);
    *len = n > 0 && (size_t)n < sizeof text ? ra_parse_key(text, (size_t)n, key) : 0;
    if (*len == 0) {
        fprintf(stderr, "rig-agent: --rig-key-file %s: not a key (32 to 128 hexadecimal digits)\n", path);
        return 2;
    }
    return 0;
}

static int random_bytes(uint8_t *b, size_t n) {
    int fd = open("/dev/urandom", O_RDONLY);
    ssize_t got = fd < 0 ? -1 : read(fd, b, n);
    if (fd >= 0) close(fd);
    return got == (ssize_t)n ? 0 : -1;
}

static void add_ns(struct timespec *t, long ns) {
    t->tv_nsec += ns;
    while (t->tv_nsec >= 1000000000L) {
        t->tv_nsec -= 1000000000L;
        t->tv_sec++;
    }
}

int main(int argc, char **argv) {
    const char *listen = "127.0.0.1:9750", *key_path = NULL;
    char host[64];
    const char *colon;
    uint8_t key[64], seed[32], buf[RA_MAX_LEN + 1], out[RA_MAX_LEN];
    size_t key_len = 0;
    uint32_t boot;
    int i, fd, rc;
    long port;
    struct sockaddr_in addr;
    socklen_t alen = sizeof addr;
    static ra_agent agent;
    static plant rig;
    const double dt = 1e-3;
    struct timespec next;

    for (i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--listen") == 0 && i + 1 < argc) listen = argv[++i];
        else if (strcmp(argv[i], "--rig-key-file") == 0 && i + 1 < argc) key_path = argv[++i];
        else return usage("unknown or incomplete option");
    }
    if (!key_path) return usage("--rig-key-file FILE is needed (the console's key)");
    if ((rc = read_key(key_path, key, &key_len)) != 0) return rc;
    colon = strrchr(listen, ':');
    port = colon ? strtol(colon + 1, NULL, 10) : -1;
    if (!colon || (size_t)(colon - listen) >= sizeof host || port < 0 || port > 65535)
        return usage("--listen takes HOST:PORT (an IPv4 address)");
    memcpy(host, listen, (size_t)(colon - listen));
    host[colon - listen] = 0;
    memset(&addr, 0, sizeof addr);
    addr.sin_family = AF_INET;
    addr.sin_port = htons((uint16_t)port);
    if (inet_pton(AF_INET, host, &addr.sin_addr) != 1) return usage("--listen: not an IPv4 address");
    if (random_bytes(seed, sizeof seed) != 0 || random_bytes((uint8_t *)&boot, sizeof boot) != 0) {
        fprintf(stderr, "rig-agent: cannot read /dev/urandom\n");
        return 1;
    }
    fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (fd < 0 || bind(fd, (struct sockaddr *)&addr, sizeof addr) != 0 ||
        getsockname(fd, (struct sockaddr *)&addr, &alen) != 0 ||
        fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK) != 0) {
        fprintf(stderr, "rig-agent: cannot listen on %s: %s\n", listen, strerror(errno));
        return 1;
    }
    geometry();
    plant_init(&rig);
    if (ra_init(&agent, RA_RIG_RRR3, key, key_len, seed, boot | 1u, 1.0 / dt) != 0) return usage("bad key length");
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    fprintf(stderr, "rig-agent: a rrr3 on udp://%s:%u\n", host, (unsigned)ntohs(addr.sin_port));
    clock_gettime(CLOCK_MONOTONIC, &next);
    while (!stop) {
        ra_output o;
        ra_sensors s;
        uint64_t to;
        size_t n;
        int k;
        add_ns(&next, (long)(dt * 1e9));
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        for (k = 0; k < 64; k++) {
            struct sockaddr_in from;
            socklen_t flen = sizeof from;
            ssize_t got = recvfrom(fd, buf, sizeof buf, 0, (struct sockaddr *)&from, &flen);
            uint64_t peer;
            if (got < 0) {
                if (errno == EAGAIN || errno == EWOULDBLOCK || errno == ECONNREFUSED || errno == EINTR) break;
                fprintf(stderr, "rig-agent: the socket failed: %s\n", strerror(errno));
                return 1;
            }
            peer = (uint64_t)ntohl(from.sin_addr.s_addr) << 16 | ntohs(from.sin_port);
            n = ra_receive(&agent, buf, (size_t)got, peer, out);
            if (n) sendto(fd, out, n, 0, (struct sockaddr *)&from, flen);
        }
        ra_step(&agent, rig.theta, &o);
        hw_sense(&rig, &s);
        n = ra_sensors_frame(&agent, &s, &o, out, &to);
        if (n) {
            struct sockaddr_in peer_addr;
            memset(&peer_addr, 0, sizeof peer_addr);
            peer_addr.sin_family = AF_INET;
            peer_addr.sin_addr.s_addr = htonl((uint32_t)(to >> 16));
            peer_addr.sin_port = htons((uint16_t)(to & 0xffff));
            sendto(fd, out, n, 0, (struct sockaddr *)&peer_addr, sizeof peer_addr);
        }
        hw_apply(&rig, &o, dt);
    }
    close(fd);
    return 0;
}
