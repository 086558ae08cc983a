/*
 * aj_xcp.c - XCP slave protocol layer (see aj_xcp.h).
 *
 * Byte order of every multi-byte field: Intel (little-endian), as CONNECT
 * announces; address granularity one byte. Every length is checked against
 * the packet before a field is read, every transfer against its region
 * before a byte is copied, so a malformed packet gets an error response and
 * never a read or write outside the regions.
 */
#include "aj_xcp.h"

#include <stddef.h>
#include <string.h>

/* Command codes (XCP 1.x). */
#define CMD_CONNECT 0xFFu
#define CMD_DISCONNECT 0xFEu
#define CMD_GET_STATUS 0xFDu
#define CMD_SYNCH 0xFCu
#define CMD_GET_COMM_MODE_INFO 0xFBu
#define CMD_GET_ID 0xFAu
#define CMD_SET_MTA 0xF6u
#define CMD_UPLOAD 0xF5u
#define CMD_SHORT_UPLOAD 0xF4u
#define CMD_DOWNLOAD 0xF0u
#define CMD_SHORT_DOWNLOAD 0xEDu
#define CMD_SET_CAL_PAGE 0xEBu
#define CMD_GET_CAL_PAGE 0xEAu
#define CMD_SET_DAQ_PTR 0xE2u
#define CMD_WRITE_DAQ 0xE1u
#define CMD_SET_DAQ_LIST_MODE 0xE0u
#define CMD_START_STOP_DAQ_LIST 0xDEu
#define CMD_START_STOP_SYNCH 0xDDu
#define CMD_GET_DAQ_PROCESSOR_INFO 0xDAu
#define CMD_GET_DAQ_RESOLUTION_INFO 0xD9u
#define CMD_FREE_DAQ 0xD6u
#define CMD_ALLOC_DAQ 0xD5u
#define CMD_ALLOC_ODT 0xD4u
#define CMD_ALLOC_ODT_ENTRY 0xD3u
#define CMD_CLEAR_DAQ_LIST 0xE3u
#define CMD_GET_DAQ_LIST_MODE 0xDFu

#define RESOURCE_DAQ 0x04u
#define DAQ_MODE_TIMESTAMP 0x10u
/* GET_DAQ_PROCESSOR_INFO: dynamic configuration, prescaler, timestamps. */
#define DAQ_PROPERTIES 0x13u
/* GET_DAQ_RESOLUTION_INFO: DWORD timestamps, unit 1 us, not fixed: a list has them when
 * SET_DAQ_LIST_MODE asks (mode bit 0x10). */
#define TIMESTAMP_MODE (0x04u | (3u << 4))
/* Bytes before the entries of a DTO: the PID, and on a list's first ODT room for the timestamp
 * (1 + AJ_XCP_TIMESTAMP_BYTES). */
#define HEAD_ODT ((uint16_t)1u)
#define HEAD_FIRST_ODT ((uint16_t)5u)

#define GET_ID_EPK 5u
#define RESOURCE_CAL_PAG 0x01u
#define COMM_MODE_OPTIONAL 0x80u /* GET_COMM_MODE_INFO is available */
#define CAL_PAGE_ECU 0x01u
#define CAL_PAGE_XCP 0x02u
#define CAL_PAGE_ALL 0x80u
#define VERSION_1 0x01u

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static uint32_t get_u16(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)((v >> 24) & 0xFFu);
}

static uint32_t error(uint8_t *res, uint8_t code)
{
    res[0] = AJ_XCP_PID_ERR;
    res[1] = code;
    return 2u;
}

/* The region holding [address, address + n), n >= 1, or NULL. No overflow:
 * the offset is compared against the size less n. */
static const aj_xcp_region_t *find(const aj_xcp_t *x, uint32_t address, uint32_t n)
{
    const aj_xcp_region_t *found = NULL;
    uint32_t k;
    for (k = 0u; (found == NULL) && (k < x->n_regions); ++k) {
        const aj_xcp_region_t *r = &x->regions[k];
        if ((address >= r->address) && (n <= r->size) && ((address - r->address) <= (r->size - n))) {
            found = r;
        }
    }
    return found;
}

/* The bytes of region r on page: its reference copy on the reference page, else its working copy;
 * the one it has when it has one only (NULL if neither). */
static const uint8_t *page_bytes(const aj_xcp_region_t *r, uint8_t page)
{
    const uint8_t *src = ((page == AJ_XCP_PAGE_REFERENCE) && (r->ref != NULL)) ? r->ref : r->working;
    if (src == NULL) {
        src = r->ref;
    }
    return src;
}

/* n bytes from the XCP page at address into dst; 0 or an error code. */
static uint8_t read_memory(const aj_xcp_t *x, uint32_t address, uint32_t n, uint8_t *dst)
{
    const aj_xcp_region_t *r = find(x, address, n);
    uint8_t rc = 0u;
    if (r == NULL) {
        rc = AJ_XCP_ERR_ACCESS_DENIED;
    } else {
        const uint8_t *src = page_bytes(r, x->xcp_page);
        if (src == NULL) {
            rc = AJ_XCP_ERR_ACCESS_DENIED;
        } else {
            (void)memcpy(dst, &src[address - r->address], n);
        }
    }
    return rc;
}

/* n bytes of src to the working page at address; 0 or an error code. */
static uint8_t write_memory(aj_xcp_t *x, uint32_t address, uint32_t n, const uint8_t *src)
{
    const aj_xcp_region_t *r = find(x, address, n);
    uint8_t rc = 0u;
    if ((r == NULL) || ((r->flags & AJ_XCP_WRITABLE) == 0u) || (r->working == NULL)) {
        rc = AJ_XCP_ERR_ACCESS_DENIED; /* not calibration memory */
    } else if (x->xcp_page != AJ_XCP_PAGE_WORKING) {
        rc = AJ_XCP_ERR_WRITE_PROTECTED; /* the reference page is const */
    } else {
        (void)memcpy(&r->working[address - r->address], src, n);
        x->events |= AJ_XCP_EVENT_WRITTEN;
    }
    return rc;
}

void aj_xcp_init(aj_xcp_t *x, const aj_xcp_region_t *regions, uint32_t n_regions, uint32_t epk_address,
                 uint32_t epk_length)
{
    if (x != NULL) {
        x->regions = regions;
        x->n_regions = (regions != NULL) ? n_regions : 0u;
        x->epk_address = epk_address;
        x->epk_length = epk_length;
        x->mta = 0u;
        x->events = 0u;
        x->connected = 0u;
        x->ecu_page = AJ_XCP_PAGE_WORKING;
        x->xcp_page = AJ_XCP_PAGE_WORKING;
        x->n_daq = 0u;
        x->n_odt = 0u;
        x->n_entries = 0u;
        x->alloc = 0u;
        x->ptr_valid = 0u;
        x->ptr_daq = 0u;
        x->ptr_entry = 0u;
        x->ptr_end = 0u;
        x->ptr_first = 0u;
        x->ptr_head = 0u;
    }
}

uint32_t aj_xcp_daq_running(const aj_xcp_t *x)
{
    uint32_t running = 0u;
    if (x != NULL) {
        uint32_t k;
        for (k = 0u; k < x->n_daq; ++k) {
            running |= x->daq[k].running;
        }
    }
    return running;
}

static void free_daq(aj_xcp_t *x)
{
    x->n_daq = 0u;
    x->n_odt = 0u;
    x->n_entries = 0u;
    x->alloc = 0u;
    x->ptr_valid = 0u;
}

/* Bytes of the DTO of the ODT the DAQ pointer is in, with the entries written so far: the PID, the
 * timestamp's room on a list's first ODT, the entries before the pointer. */
static uint32_t odt_bytes(const aj_xcp_t *x)
{
    uint32_t n = x->ptr_head;
    uint32_t k;
    for (k = x->ptr_first; k < x->ptr_entry; ++k) {
        n += x->entry[k].size;
    }
    return n;
}

/* The DAQ commands; res[] holds the response, the return value its length. */
static uint32_t daq_command(aj_xcp_t *x, const uint8_t *cmd, uint32_t len, uint8_t *res)
{
    uint32_t out = 1u;
    uint32_t k;
    res[0] = AJ_XCP_PID_RES;
    switch (cmd[0]) {
    case CMD_FREE_DAQ:
        free_daq(x);
        break;
    case CMD_ALLOC_DAQ:
        if (len < 4u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if (x->alloc > 1u) {
            out = error(res, AJ_XCP_ERR_SEQUENCE); /* FREE_DAQ first */
        } else if (get_u16(&cmd[2]) > AJ_XCP_MAX_DAQ) {
            out = error(res, AJ_XCP_ERR_MEMORY_OVERFLOW);
        } else {
            x->n_daq = (uint16_t)get_u16(&cmd[2]);
            for (k = 0u; k < x->n_daq; ++k) {
                x->daq[k].first_odt = 0u;
                x->daq[k].n_odt = 0u;
                x->daq[k].event = 0u;
                x->daq[k].prescaler = 1u;
                x->daq[k].count = 0u;
                x->daq[k].mode = 0u;
                x->daq[k].selected = 0u;
                x->daq[k].running = 0u;
            }
            x->alloc = 1u;
        }
        break;
    case CMD_ALLOC_ODT:
        if (len < 5u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if ((x->alloc != 1u) && (x->alloc != 2u)) {
            out = error(res, AJ_XCP_ERR_SEQUENCE);
        } else if (get_u16(&cmd[2]) >= x->n_daq) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
        } else if (x->daq[get_u16(&cmd[2])].n_odt != 0u) {
            out = error(res, AJ_XCP_ERR_SEQUENCE); /* once per list */
        } else if (((uint32_t)x->n_odt + cmd[4]) > AJ_XCP_MAX_ODT) {
            out = error(res, AJ_XCP_ERR_MEMORY_OVERFLOW);
        } else {
            aj_xcp_daq_t *d = &x->daq[get_u16(&cmd[2])];
            d->first_odt = x->n_odt;
            d->n_odt = cmd[4];
            for (k = 0u; k < cmd[4]; ++k) {
                x->odt[x->n_odt + k].first_entry = 0u;
                x->odt[x->n_odt + k].n_entries = 0u;
            }
            x->n_odt = (uint16_t)(x->n_odt + cmd[4]);
            x->alloc = 2u;
        }
        break;
    case CMD_ALLOC_ODT_ENTRY:
        if (len < 6u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if ((x->alloc != 2u) && (x->alloc != 3u)) {
            out = error(res, AJ_XCP_ERR_SEQUENCE);
        } else if ((get_u16(&cmd[2]) >= x->n_daq) || (cmd[4] >= x->daq[get_u16(&cmd[2])].n_odt)) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
        } else {
            aj_xcp_odt_t *o = &x->odt[x->daq[get_u16(&cmd[2])].first_odt + cmd[4]];
            if (o->n_entries != 0u) {
                out = error(res, AJ_XCP_ERR_SEQUENCE);
            } else if (((uint32_t)x->n_entries + cmd[5]) > AJ_XCP_MAX_ENTRIES) {
                out = error(res, AJ_XCP_ERR_MEMORY_OVERFLOW);
            } else {
                o->first_entry = x->n_entries;
                o->n_entries = cmd[5];
                for (k = 0u; k < cmd[5]; ++k) {
                    x->entry[x->n_entries + k].address = 0u;
                    x->entry[x->n_entries + k].size = 0u;
                }
                x->n_entries = (uint16_t)(x->n_entries + cmd[5]);
                x->alloc = 3u;
            }
        }
        break;
    case CMD_SET_DAQ_PTR:
        if (len < 6u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if ((get_u16(&cmd[2]) >= x->n_daq) || (cmd[4] >= x->daq[get_u16(&cmd[2])].n_odt) ||
                   (cmd[5] >= x->odt[x->daq[get_u16(&cmd[2])].first_odt + cmd[4]].n_entries)) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
        } else {
            const aj_xcp_odt_t *o = &x->odt[x->daq[get_u16(&cmd[2])].first_odt + cmd[4]];
            x->ptr_daq = (uint16_t)get_u16(&cmd[2]);
            x->ptr_first = o->first_entry;
            x->ptr_entry = (uint16_t)(o->first_entry + cmd[5]);
            x->ptr_end = (uint16_t)(o->first_entry + o->n_entries);
            x->ptr_head = (cmd[4] == 0u) ? HEAD_FIRST_ODT : HEAD_ODT;
            x->ptr_valid = 1u;
        }
        break;
    case CMD_WRITE_DAQ:
        if (len < 8u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if ((x->ptr_valid == 0u) || (x->ptr_entry >= x->ptr_end)) {
            out = error(res, AJ_XCP_ERR_SEQUENCE); /* no SET_DAQ_PTR, or past the ODT's entries */
        } else if (x->daq[x->ptr_daq].running != 0u) {
            out = error(res, AJ_XCP_ERR_DAQ_ACTIVE);
        } else if ((cmd[1] != 0xFFu) || (cmd[2] == 0u) || (cmd[2] > (AJ_XCP_MAX_DTO - 1u - AJ_XCP_TIMESTAMP_BYTES)) ||
                   (cmd[3] != 0u)) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE); /* bit entries, sizes, extensions this slave has not */
        } else if (find(x, get_u32(&cmd[4]), cmd[2]) == NULL) {
            out = error(res, AJ_XCP_ERR_ACCESS_DENIED); /* nothing to measure there */
        } else if ((odt_bytes(x) + cmd[2]) > AJ_XCP_MAX_DTO) {
            out = error(res, AJ_XCP_ERR_DAQ_CONFIG); /* the ODT would not fit one DTO */
        } else {
            x->entry[x->ptr_entry].address = get_u32(&cmd[4]);
            x->entry[x->ptr_entry].size = cmd[2];
            x->ptr_entry++;
        }
        break;
    case CMD_SET_DAQ_LIST_MODE:
        if (len < 8u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if ((get_u16(&cmd[2]) >= x->n_daq) || (get_u16(&cmd[4]) >= AJ_XCP_EVENTS) || (cmd[6] == 0u)) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
        } else if ((cmd[1] & (uint8_t)~DAQ_MODE_TIMESTAMP) != 0u) {
            out = error(res, AJ_XCP_ERR_MODE_NOT_VALID); /* STIM, alternating, PID_OFF: not supported */
        } else {
            aj_xcp_daq_t *d = &x->daq[get_u16(&cmd[2])];
            d->mode = cmd[1];
            d->event = (uint16_t)get_u16(&cmd[4]);
            d->prescaler = cmd[6];
            d->count = 0u;
        }
        break;
    case CMD_START_STOP_DAQ_LIST:
        if (len < 4u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if ((get_u16(&cmd[2]) >= x->n_daq) || (cmd[1] > 2u)) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
        } else {
            aj_xcp_daq_t *d = &x->daq[get_u16(&cmd[2])];
            if (cmd[1] == 2u) {
                d->selected = 1u;
            } else {
                d->running = cmd[1];
                d->count = 0u;
            }
            res[1] = (uint8_t)(d->first_odt & 0xFFu); /* FIRST_PID */
            out = 2u;
        }
        break;
    case CMD_START_STOP_SYNCH:
        if (len < 2u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if (cmd[1] > 2u) {
            out = error(res, AJ_XCP_ERR_MODE_NOT_VALID);
        } else {
            for (k = 0u; k < x->n_daq; ++k) {
                if (cmd[1] == 0u) {
                    x->daq[k].running = 0u;
                } else if (x->daq[k].selected != 0u) {
                    x->daq[k].running = (cmd[1] == 1u) ? 1u : 0u;
                    x->daq[k].count = 0u;
                } else {
                    /* not selected: unchanged */
                }
                x->daq[k].selected = 0u;
            }
        }
        break;
    case CMD_CLEAR_DAQ_LIST:
        if (len < 4u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if (get_u16(&cmd[2]) >= x->n_daq) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
        } else {
            aj_xcp_daq_t *d = &x->daq[get_u16(&cmd[2])];
            uint32_t j;
            d->running = 0u;
            d->selected = 0u;
            for (j = 0u; j < d->n_odt; ++j) {
                const aj_xcp_odt_t *o = &x->odt[d->first_odt + j];
                for (k = 0u; k < o->n_entries; ++k) {
                    x->entry[o->first_entry + k].address = 0u;
                    x->entry[o->first_entry + k].size = 0u;
                }
            }
        }
        break;
    case CMD_GET_DAQ_LIST_MODE:
        if (len < 4u) {
            out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
        } else if (get_u16(&cmd[2]) >= x->n_daq) {
            out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
        } else {
            const aj_xcp_daq_t *d = &x->daq[get_u16(&cmd[2])];
            res[1] = (uint8_t)(d->mode | ((d->selected != 0u) ? 0x01u : 0u) | ((d->running != 0u) ? 0x80u : 0u));
            res[2] = 0u;
            res[3] = 0u;
            res[4] = (uint8_t)(d->event & 0xFFu);
            res[5] = (uint8_t)(((uint32_t)d->event >> 8u) & 0xFFu);
            res[6] = (uint8_t)(d->prescaler & 0xFFu);
            res[7] = 0u; /* priority */
            out = 8u;
        }
        break;
    case CMD_GET_DAQ_PROCESSOR_INFO:
        res[1] = DAQ_PROPERTIES;
        res[2] = (uint8_t)(AJ_XCP_MAX_DAQ & 0xFFu); /* MAX_DAQ */
        res[3] = (uint8_t)(((uint32_t)AJ_XCP_MAX_DAQ >> 8u) & 0xFFu);
        res[4] = (uint8_t)(AJ_XCP_EVENTS & 0xFFu); /* MAX_EVENT_CHANNEL */
        res[5] = 0u;
        res[6] = 0u; /* MIN_DAQ */
        res[7] = 0u; /* DAQ_KEY_BYTE: absolute ODT numbers */
        out = 8u;
        break;
    default: /* CMD_GET_DAQ_RESOLUTION_INFO */
        res[1] = 1u; /* granularity of an ODT entry, DAQ */
        res[2] = (uint8_t)(AJ_XCP_MAX_DTO - 1u - AJ_XCP_TIMESTAMP_BYTES); /* largest ODT entry, DAQ */
        res[3] = 1u;
        res[4] = 0u; /* no STIM */
        res[5] = TIMESTAMP_MODE;
        res[6] = 1u; /* TIMESTAMP_TICKS */
        res[7] = 0u;
        out = 8u;
        break;
    }
    return out;
}

/* The entries of ODT o fit one DTO after the PID and, on a list's first ODT with timestamps, the
 * timestamp; their bytes from the page the ECU runs on, else 0 (the entry size is unknown). */
static uint32_t odt_packet(const aj_xcp_t *x, const aj_xcp_odt_t *o, uint8_t pid, const uint8_t *ts, uint8_t *p,
                           uint32_t cap)
{
    uint32_t n = 1u;
    uint32_t k;
    if (ts != NULL) {
        n += AJ_XCP_TIMESTAMP_BYTES;
    }
    for (k = 0u; k < o->n_entries; ++k) {
        n += x->entry[o->first_entry + k].size;
    }
    if ((n > cap) || (n > AJ_XCP_MAX_DTO)) {
        n = 0u;
    } else {
        uint32_t pos = 1u;
        p[0] = pid;
        if (ts != NULL) {
            (void)memcpy(&p[1], ts, AJ_XCP_TIMESTAMP_BYTES);
            pos += AJ_XCP_TIMESTAMP_BYTES;
        }
        for (k = 0u; k < o->n_entries; ++k) {
            const aj_xcp_entry_t *e = &x->entry[o->first_entry + k];
            const aj_xcp_region_t *r = find(x, e->address, e->size);
            const uint8_t *src = (r != NULL) ? page_bytes(r, x->ecu_page) : NULL;
            if ((src != NULL) && (e->size > 0u)) {
                (void)memcpy(&p[pos], &src[e->address - r->address], e->size);
            } else if (e->size > 0u) {
                (void)memset(&p[pos], 0, e->size);
            } else {
                /* an entry never written: no bytes */
            }
            pos += e->size;
        }
    }
    return n;
}

uint32_t aj_xcp_event(aj_xcp_t *x, uint16_t event, uint32_t timestamp, uint8_t *buf, uint32_t cap,
                      uint16_t *lengths, uint32_t max_packets)
{
    uint32_t packets = 0u;
    if ((x != NULL) && (buf != NULL) && (lengths != NULL) && (x->connected != 0u)) {
        uint32_t used = 0u;
        uint32_t k;
        uint8_t ts[AJ_XCP_TIMESTAMP_BYTES];
        put_u32(ts, timestamp);
        for (k = 0u; k < x->n_daq; ++k) {
            aj_xcp_daq_t *d = &x->daq[k];
            if ((d->running != 0u) && (d->event == event)) {
                d->count++;
                if (d->count >= d->prescaler) {
                    uint32_t j;
                    d->count = 0u;
                    for (j = 0u; (j < d->n_odt) && (packets < max_packets); ++j) {
                        const uint8_t *stamp = ((j == 0u) && ((d->mode & DAQ_MODE_TIMESTAMP) != 0u)) ? ts : NULL;
                        uint32_t n = odt_packet(x, &x->odt[d->first_odt + j], (uint8_t)((d->first_odt + j) & 0xFFu),
                                                stamp, &buf[used], cap - used);
                        if (n > 0u) {
                            lengths[packets] = (uint16_t)n;
                            used += n;
                            packets++;
                        }
                    }
                }
            }
        }
    }
    return packets;
}

uint32_t aj_xcp_take_events(aj_xcp_t *x)
{
    uint32_t e = 0u;
    if (x != NULL) {
        e = x->events;
        x->events = 0u;
    }
    return e;
}

static uint32_t on_connect(aj_xcp_t *x, uint8_t *res)
{
    x->connected = 1u;
    x->events |= AJ_XCP_EVENT_CONNECTED;
    res[0] = AJ_XCP_PID_RES;
    res[1] = (uint8_t)(RESOURCE_CAL_PAG | RESOURCE_DAQ);
    res[2] = COMM_MODE_OPTIONAL; /* Intel byte order, byte granularity, no slave block mode */
    res[3] = (uint8_t)AJ_XCP_MAX_CTO;
    res[4] = (uint8_t)(AJ_XCP_MAX_DTO & 0xFFu);
    res[5] = (uint8_t)(((uint32_t)AJ_XCP_MAX_DTO >> 8u) & 0xFFu);
    res[6] = VERSION_1;
    res[7] = VERSION_1;
    return 8u;
}

static uint32_t upload(aj_xcp_t *x, uint32_t address, uint32_t n, uint8_t *res)
{
    uint32_t out;
    if ((n == 0u) || (n > (AJ_XCP_MAX_CTO - 1u))) {
        out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
    } else {
        uint8_t rc = read_memory(x, address, n, &res[1]);
        if (rc != 0u) {
            out = error(res, rc);
        } else {
            res[0] = AJ_XCP_PID_RES;
            x->mta = address + n;
            out = 1u + n;
        }
    }
    return out;
}

static uint32_t download(aj_xcp_t *x, uint32_t address, uint32_t n, const uint8_t *data, uint32_t max_n,
                         uint8_t *res)
{
    uint32_t out;
    if ((n == 0u) || (n > max_n)) {
        out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
    } else {
        uint8_t rc = write_memory(x, address, n, data);
        if (rc != 0u) {
            out = error(res, rc);
        } else {
            res[0] = AJ_XCP_PID_RES;
            x->mta = address + n;
            out = 1u;
        }
    }
    return out;
}

static uint32_t set_cal_page(aj_xcp_t *x, uint8_t mode, uint8_t segment, uint8_t page, uint8_t *res)
{
    uint32_t out = 1u;
    if (((mode & (CAL_PAGE_ECU | CAL_PAGE_XCP)) == 0u) ||
        ((mode & (uint8_t)~(CAL_PAGE_ECU | CAL_PAGE_XCP | CAL_PAGE_ALL)) != 0u)) {
        out = error(res, AJ_XCP_ERR_MODE_NOT_VALID);
    } else if ((segment != 0u) && ((mode & CAL_PAGE_ALL) == 0u)) {
        out = error(res, AJ_XCP_ERR_SEGMENT_NOT_VALID);
    } else if (page > AJ_XCP_PAGE_REFERENCE) {
        out = error(res, AJ_XCP_ERR_PAGE_NOT_VALID);
    } else {
        if ((mode & CAL_PAGE_ECU) != 0u) {
            if (x->ecu_page != page) {
                x->events |= AJ_XCP_EVENT_ECU_PAGE;
            }
            x->ecu_page = page;
        }
        if ((mode & CAL_PAGE_XCP) != 0u) {
            x->xcp_page = page;
        }
        res[0] = AJ_XCP_PID_RES;
    }
    return out;
}

uint32_t aj_xcp_command(aj_xcp_t *x, const uint8_t *cmd, uint32_t len, uint8_t *res)
{
    uint32_t out = 0u;
    if ((x == NULL) || (cmd == NULL) || (res == NULL) || (len == 0u)) {
        out = 0u; /* nothing to answer */
    } else if (len > AJ_XCP_MAX_CTO) {
        out = (x->connected != 0u) ? error(res, AJ_XCP_ERR_CMD_SYNTAX) : 0u; /* longer than any command */
    } else if (cmd[0] == CMD_CONNECT) {
        out = (len >= 2u) ? on_connect(x, res) : error(res, AJ_XCP_ERR_CMD_SYNTAX);
    } else if (x->connected == 0u) {
        out = 0u; /* the standard: a slave not connected answers nothing but CONNECT */
    } else {
        switch (cmd[0]) {
        case CMD_DISCONNECT:
            free_daq(x); /* the standard: DISCONNECT stops and clears the DAQ lists */
            x->connected = 0u;
            x->events |= AJ_XCP_EVENT_DISCONNECTED;
            res[0] = AJ_XCP_PID_RES;
            out = 1u;
            break;
        case CMD_GET_STATUS:
            res[0] = AJ_XCP_PID_RES;
            res[1] = (aj_xcp_daq_running(x) != 0u) ? 0x40u : 0u; /* session status: DAQ_RUNNING */
            res[2] = 0u; /* protection status: nothing locked */
            res[3] = 0u;
            res[4] = 0u; /* session configuration id */
            res[5] = 0u;
            out = 6u;
            break;
        case CMD_SYNCH:
            out = error(res, AJ_XCP_ERR_CMD_SYNCH);
            break;
        case CMD_GET_COMM_MODE_INFO:
            res[0] = AJ_XCP_PID_RES;
            res[1] = 0u;
            res[2] = 0u; /* no master block mode, no interleaved mode */
            res[3] = 0u;
            res[4] = 0u; /* MAX_BS */
            res[5] = 0u; /* MIN_ST */
            res[6] = 0u; /* QUEUE_SIZE */
            res[7] = 0x10u; /* driver version 1.0 */
            out = 8u;
            break;
        case CMD_GET_ID:
            if (len < 2u) {
                out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
            } else {
                uint32_t length = 0u; /* an identification this slave does not have: length 0 */
                if (cmd[1] == GET_ID_EPK) {
                    x->mta = x->epk_address; /* mode 0: the master uploads it from the MTA */
                    length = x->epk_length;
                }
                res[0] = AJ_XCP_PID_RES;
                res[1] = 0u;
                res[2] = 0u;
                res[3] = 0u;
                put_u32(&res[4], length);
                out = 8u;
            }
            break;
        case CMD_SET_MTA:
            if (len < 8u) {
                out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
            } else if (cmd[3] != 0u) {
                out = error(res, AJ_XCP_ERR_OUT_OF_RANGE); /* only address extension 0 */
            } else {
                x->mta = get_u32(&cmd[4]);
                res[0] = AJ_XCP_PID_RES;
                out = 1u;
            }
            break;
        case CMD_UPLOAD:
            out = (len < 2u) ? error(res, AJ_XCP_ERR_CMD_SYNTAX) : upload(x, x->mta, cmd[1], res);
            break;
        case CMD_SHORT_UPLOAD:
            if (len < 8u) {
                out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
            } else if (cmd[3] != 0u) {
                out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
            } else {
                out = upload(x, get_u32(&cmd[4]), cmd[1], res);
            }
            break;
        case CMD_DOWNLOAD:
            if ((len < 2u) || (len < (2u + (uint32_t)cmd[1]))) {
                out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
            } else {
                out = download(x, x->mta, cmd[1], &cmd[2], AJ_XCP_MAX_CTO - 2u, res);
            }
            break;
        case CMD_SHORT_DOWNLOAD:
            if ((len < 8u) || (len < (8u + (uint32_t)cmd[1]))) {
                out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
            } else if (cmd[3] != 0u) {
                out = error(res, AJ_XCP_ERR_OUT_OF_RANGE);
            } else {
                out = download(x, get_u32(&cmd[4]), cmd[1], &cmd[8], AJ_XCP_MAX_CTO - 8u, res);
            }
            break;
        case CMD_SET_CAL_PAGE:
            out = (len < 4u) ? error(res, AJ_XCP_ERR_CMD_SYNTAX) : set_cal_page(x, cmd[1], cmd[2], cmd[3], res);
            break;
        case CMD_GET_CAL_PAGE:
            if (len < 3u) {
                out = error(res, AJ_XCP_ERR_CMD_SYNTAX);
            } else if ((cmd[1] != CAL_PAGE_ECU) && (cmd[1] != CAL_PAGE_XCP)) {
                out = error(res, AJ_XCP_ERR_MODE_NOT_VALID);
            } else if (cmd[2] != 0u) {
                out = error(res, AJ_XCP_ERR_SEGMENT_NOT_VALID);
            } else {
                res[0] = AJ_XCP_PID_RES;
                res[1] = 0u;
                res[2] = 0u;
                res[3] = (cmd[1] == CAL_PAGE_ECU) ? x->ecu_page : x->xcp_page;
                out = 4u;
            }
            break;
        case CMD_FREE_DAQ:
        case CMD_ALLOC_DAQ:
        case CMD_ALLOC_ODT:
        case CMD_ALLOC_ODT_ENTRY:
        case CMD_SET_DAQ_PTR:
        case CMD_WRITE_DAQ:
        case CMD_SET_DAQ_LIST_MODE:
        case CMD_START_STOP_DAQ_LIST:
        case CMD_START_STOP_SYNCH:
        case CMD_GET_DAQ_PROCESSOR_INFO:
        case CMD_GET_DAQ_RESOLUTION_INFO:
        case CMD_CLEAR_DAQ_LIST:
        case CMD_GET_DAQ_LIST_MODE:
            out = daq_command(x, cmd, len, res);
            break;
        default:
            out = error(res, AJ_XCP_ERR_CMD_UNKNOWN);
            break;
        }
    }
    return out;
}
