/*
 * aj_xcp_udp.c - XCP on UDP/IP for the SIL build: the thin platform layer
 * under aj_xcp.c (POSIX sockets; an ECU project replaces this file with its
 * own Ethernet driver and keeps aj_xcp.c).
 *
 * Framing (XCP on Ethernet): every packet in a datagram is preceded by a
 * 4-byte header, LEN (bytes of the packet) and CTR (a counter), both
 * little-endian WORDs; a datagram may hold several packets. The slave's
 * responses count their own CTR. It binds to a loopback address only, never
 * blocks, and handles at most a bounded number of datagrams per poll.
 */
#define _POSIX_C_SOURCE 200112L

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "aj_xcp.h"

#define HEADER 4u
#define DATAGRAM_MAX 1500u

typedef struct aj_xcp_udp {
    int fd;
    uint16_t ctr;             /* CTR of the next response */
    uint8_t have_master;      /* a master has sent a datagram (its address is known) */
    struct sockaddr_in master;
} aj_xcp_udp_t;

/* sizeof(aj_xcp_udp_t) and sizeof(aj_xcp_t), for a binding that allocates them. */
uint32_t aj_xcp_udp_sizeof(void);
uint32_t aj_xcp_sizeof(void);
int aj_xcp_udp_open(aj_xcp_udp_t *u, const char *ip, uint16_t port);
uint16_t aj_xcp_udp_port(const aj_xcp_udp_t *u);
uint32_t aj_xcp_udp_poll(aj_xcp_udp_t *u, aj_xcp_t *x, uint32_t max_datagrams);
uint32_t aj_xcp_udp_event(aj_xcp_udp_t *u, aj_xcp_t *x, uint16_t event, uint32_t timestamp);
void aj_xcp_udp_close(aj_xcp_udp_t *u);

uint32_t aj_xcp_udp_sizeof(void)
{
    return (uint32_t)sizeof(aj_xcp_udp_t);
}

uint32_t aj_xcp_sizeof(void)
{
    return (uint32_t)sizeof(aj_xcp_t);
}

/* Bind a non-blocking UDP socket to ip:port (port 0: any free one), ip a
 * loopback address (127.0.0.0/8). Returns 0, -1 for a bad or non-loopback
 * address, -2 when the socket cannot be made or bound (errno tells). */
int aj_xcp_udp_open(aj_xcp_udp_t *u, const char *ip, uint16_t port)
{
    struct sockaddr_in a;
    int rc = 0;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons(port);
    if ((u == NULL) || (ip == NULL) || (inet_pton(AF_INET, ip, &a.sin_addr) != 1) ||
        ((ntohl(a.sin_addr.s_addr) >> 24) != 127u)) {
        rc = -1;
    } else {
        u->fd = socket(AF_INET, SOCK_DGRAM, 0);
        u->ctr = 0u;
        u->have_master = 0u;
        if ((u->fd < 0) || (fcntl(u->fd, F_SETFL, fcntl(u->fd, F_GETFL, 0) | O_NONBLOCK) != 0) ||
            (bind(u->fd, (const struct sockaddr *)&a, sizeof a) != 0)) {
            int saved = errno;
            if (u->fd >= 0) {
                (void)close(u->fd);
            }
            u->fd = -1;
            errno = saved;
            rc = -2;
        }
    }
    return rc;
}

uint16_t aj_xcp_udp_port(const aj_xcp_udp_t *u)
{
    struct sockaddr_in a;
    socklen_t n = sizeof a;
    uint16_t port = 0u;
    if ((u != NULL) && (u->fd >= 0) && (getsockname(u->fd, (struct sockaddr *)&a, &n) == 0)) {
        port = ntohs(a.sin_port);
    }
    return port;
}

/* Every pending datagram (at most max_datagrams): each packet in it to
 * aj_xcp_command, the responses sent back to its sender in one datagram.
 * A packet whose LEN runs past the datagram ends the datagram (the rest is
 * not a packet). Returns the number of datagrams handled. */
uint32_t aj_xcp_udp_poll(aj_xcp_udp_t *u, aj_xcp_t *x, uint32_t max_datagrams)
{
    uint8_t in[DATAGRAM_MAX];
    uint8_t out[DATAGRAM_MAX];
    uint8_t res[AJ_XCP_MAX_CTO];
    uint32_t handled = 0u;
    if ((u == NULL) || (x == NULL) || (u->fd < 0)) {
        return 0u;
    }
    while (handled < max_datagrams) {
        struct sockaddr_in from;
        socklen_t from_len = sizeof from;
        ssize_t got = recvfrom(u->fd, in, sizeof in, 0, (struct sockaddr *)&from, &from_len);
        uint32_t pos = 0u;
        uint32_t n_out = 0u;
        if (got < 0) {
            break; /* nothing pending (EAGAIN) or an error: try again next sample */
        }
        handled++;
        while ((pos + HEADER) <= (uint32_t)got) {
            uint32_t len = (uint32_t)in[pos] | ((uint32_t)in[pos + 1u] << 8);
            uint32_t r;
            if ((len == 0u) || ((pos + HEADER + len) > (uint32_t)got)) {
                break;
            }
            r = aj_xcp_command(x, &in[pos + HEADER], len, res);
            if ((r > 0u) && ((n_out + HEADER + r) <= sizeof out)) {
                out[n_out] = (uint8_t)(r & 0xFFu);
                out[n_out + 1u] = (uint8_t)((r >> 8) & 0xFFu);
                out[n_out + 2u] = (uint8_t)(u->ctr & 0xFFu);
                out[n_out + 3u] = (uint8_t)((u->ctr >> 8) & 0xFFu);
                memcpy(&out[n_out + HEADER], res, r);
                n_out += HEADER + r;
                u->ctr++;
            }
            pos += HEADER + len;
        }
        if (n_out > 0u) {
            /* The DTOs go to the sender of the last answered command (a stray or
             * unconnected datagram gets no answer and does not take them over). */
            u->master = from;
            u->have_master = 1u;
            (void)sendto(u->fd, out, n_out, 0, (const struct sockaddr *)&from, from_len);
        }
    }
    return handled;
}

/* Event channel `event` at `timestamp` (us): the DTO packets of the running
 * DAQ lists to the master that last sent a command, framed, as many per
 * datagram as fit. Returns the packets sent. */
uint32_t aj_xcp_udp_event(aj_xcp_udp_t *u, aj_xcp_t *x, uint16_t event, uint32_t timestamp)
{
    uint8_t dto[AJ_XCP_MAX_ODT * AJ_XCP_MAX_DTO]; /* every ODT of every list at its largest */
    uint16_t lengths[AJ_XCP_MAX_ODT];
    uint8_t out[DATAGRAM_MAX];
    uint32_t n;
    uint32_t k;
    uint32_t pos = 0u;
    uint32_t n_out = 0u;
    uint32_t sent = 0u;
    if ((u == NULL) || (x == NULL) || (u->fd < 0) || (u->have_master == 0u)) {
        return 0u;
    }
    n = aj_xcp_event(x, event, timestamp, dto, (uint32_t)sizeof dto, lengths, AJ_XCP_MAX_ODT);
    for (k = 0u; k < n; ++k) {
        uint32_t len = lengths[k];
        if ((n_out + HEADER + len) > sizeof out) {
            (void)sendto(u->fd, out, n_out, 0, (const struct sockaddr *)&u->master, sizeof u->master);
            n_out = 0u;
        }
        out[n_out] = (uint8_t)(len & 0xFFu);
        out[n_out + 1u] = (uint8_t)((len >> 8) & 0xFFu);
        out[n_out + 2u] = (uint8_t)(u->ctr & 0xFFu);
        out[n_out + 3u] = (uint8_t)((u->ctr >> 8) & 0xFFu);
        memcpy(&out[n_out + HEADER], &dto[pos], len);
        n_out += HEADER + len;
        pos += len;
        u->ctr++;
        sent++;
    }
    if (n_out > 0u) {
        (void)sendto(u->fd, out, n_out, 0, (const struct sockaddr *)&u->master, sizeof u->master);
    }
    return sent;
}

void aj_xcp_udp_close(aj_xcp_udp_t *u)
{
    if ((u != NULL) && (u->fd >= 0)) {
        (void)close(u->fd);
        u->fd = -1;
    }
}
