/*
 * aj_xcp_fuzz.c - libFuzzer harness of the XCP slave's packet handling
 * (firmware_sim/ecu/c/xcp/aj_xcp.c), built with ASan + UBSan
 * (tests/test_xcp_fuzz.py).
 *
 * Input: packets, each a length byte then that many bytes (the last one cut
 * short by the input's end: a truncated packet); after every packet an
 * event of the DAQ channel. Invariants, checked after every packet (abort
 * on a violation, which libFuzzer reports as a crash):
 *   - a response is at most AJ_XCP_MAX_CTO bytes, 0xFF or 0xFE first, and
 *     not connected only CONNECT is answered;
 *   - no guard byte around a region changes, nor any reference page or
 *     read-only region; a writable working page only on a positive
 *     response to DOWNLOAD / SHORT_DOWNLOAD;
 *   - every DTO of the event is at most AJ_XCP_MAX_DTO bytes and they fit
 *     the buffer given.
 * AJ_XCP_FUZZ_SABOTAGE=1 in the environment flips a guard byte after the
 * first positive download: the harness must then report a violation.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "aj_xcp.h"

#define GUARD 32u
#define N_REGIONS 4u

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

typedef struct page {
    uint8_t bytes[GUARD + 512u + GUARD];
} page_t;

static const uint32_t address_of[N_REGIONS] = {0x1000u, 0x2000u, 0x3000u, 0xFFFFFF00u};
static const uint32_t size_of[N_REGIONS] = {40u, 300u, 64u, 256u};
static const uint32_t writable[N_REGIONS] = {0u, AJ_XCP_WRITABLE, 0u, AJ_XCP_WRITABLE};
static const uint32_t two_pages[N_REGIONS] = {0u, 1u, 1u, 0u};

static page_t work[N_REGIONS];
static page_t ref[N_REGIONS];
static page_t work_before[N_REGIONS];
static page_t ref_before[N_REGIONS];
static aj_xcp_region_t regions[N_REGIONS];
static aj_xcp_t slave;

static void violated(const char *what, uint32_t packet)
{
    fprintf(stderr, "aj_xcp_fuzz: invariant violated at packet %u: %s\n", (unsigned)packet, what);
    abort();
}

static void check_memory(uint32_t packet, int positive_download)
{
    uint32_t k;
    for (k = 0u; k < N_REGIONS; ++k) {
        if (memcmp(ref[k].bytes, ref_before[k].bytes, sizeof ref[k].bytes) != 0) {
            violated("a reference page changed", packet);
        }
        if ((memcmp(work[k].bytes, work_before[k].bytes, GUARD) != 0) ||
            (memcmp(&work[k].bytes[GUARD + size_of[k]], &work_before[k].bytes[GUARD + size_of[k]],
                    sizeof work[k].bytes - GUARD - size_of[k]) != 0)) {
            violated("a guard byte changed", packet);
        }
        if ((memcmp(work[k].bytes, work_before[k].bytes, sizeof work[k].bytes) != 0) &&
            ((writable[k] == 0u) || (positive_download == 0))) {
            violated("memory changed without a positive download to calibration memory", packet);
        }
    }
    memcpy(work_before, work, sizeof work);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static int sabotage = -1;
    uint8_t res[AJ_XCP_MAX_CTO];
    uint8_t dto[2048];
    uint16_t lengths[AJ_XCP_MAX_ODT];
    size_t pos = 0u;
    uint32_t packet = 0u;
    uint32_t k;
    if (sabotage < 0) {
        const char *s = getenv("AJ_XCP_FUZZ_SABOTAGE");
        sabotage = ((s != NULL) && (s[0] == '1')) ? 1 : 0;
    }
    for (k = 0u; k < N_REGIONS; ++k) {
        uint32_t i;
        for (i = 0u; i < sizeof work[k].bytes; ++i) {
            work[k].bytes[i] = (uint8_t)((k * 37u + i) & 0xFFu);
            ref[k].bytes[i] = (uint8_t)((k * 91u + 3u * i) & 0xFFu);
        }
        regions[k].address = address_of[k];
        regions[k].size = size_of[k];
        regions[k].working = &work[k].bytes[GUARD];
        regions[k].ref = (two_pages[k] != 0u) ? &ref[k].bytes[GUARD] : NULL;
        regions[k].flags = writable[k];
    }
    memcpy(work_before, work, sizeof work);
    memcpy(ref_before, ref, sizeof ref);
    aj_xcp_init(&slave, regions, N_REGIONS, 0x1000u, 39u);
    while (pos < size) {
        uint32_t len = data[pos];
        uint32_t n;
        uint32_t packets;
        uint32_t total = 0u;
        uint8_t connected = slave.connected;
        int positive_download;
        const uint8_t *cmd = &data[pos + 1u];
        pos += 1u;
        if (len > (size - pos)) {
            len = (uint32_t)(size - pos); /* the last packet, truncated */
        }
        if (len == 0u) {
            continue;
        }
        n = aj_xcp_command(&slave, cmd, len, res);
        pos += len;
        packet++;
        if (n > AJ_XCP_MAX_CTO) {
            violated("a response longer than MAX_CTO", packet);
        }
        if ((n > 0u) && (res[0] != AJ_XCP_PID_RES) && (res[0] != AJ_XCP_PID_ERR)) {
            violated("a response that is neither positive nor an error packet", packet);
        }
        if ((connected == 0u) && (cmd[0] != 0xFFu) && (n != 0u)) {
            violated("an answer while not connected", packet);
        }
        positive_download = ((n > 0u) && (res[0] == AJ_XCP_PID_RES) && ((cmd[0] == 0xF0u) || (cmd[0] == 0xEDu))) ? 1 : 0;
        if ((sabotage == 1) && (positive_download != 0)) {
            work[1].bytes[0] ^= 0x01u;
        }
        check_memory(packet, positive_download);
        packets = aj_xcp_event(&slave, 0u, packet, dto, (uint32_t)sizeof dto, lengths, AJ_XCP_MAX_ODT);
        for (k = 0u; k < packets; ++k) {
            if ((lengths[k] == 0u) || (lengths[k] > AJ_XCP_MAX_DTO)) {
                violated("a DTO of 0 or more than MAX_DTO bytes", packet);
            }
            total += lengths[k];
        }
        if (total > sizeof dto) {
            violated("DTOs past the buffer", packet);
        }
        check_memory(packet, 0);
    }
    return 0;
}
