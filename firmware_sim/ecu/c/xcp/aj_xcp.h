/*
 * aj_xcp.h - XCP slave protocol layer (ASAM MCD-1 XCP 1.x, the commands a
 * calibration tool needs to identify the software, read and write memory and
 * switch calibration pages).
 *
 * C99, no heap, no recursion, no I/O: the caller hands in one command packet
 * (the bytes after the transport header) and gets the response packet back,
 * so any transport (Ethernet, CAN, a test harness) can carry it. The UDP
 * platform layer of the SIL build is aj_xcp_udp.c.
 *
 * Memory is a table of regions, each a range of the 32-bit XCP address space
 * (address extension 0) with its bytes on up to two pages: page 0 the RAM
 * working page, page 1 the reference page (const). A region without a
 * reference page is the same memory on both pages. Only regions flagged
 * AJ_XCP_WRITABLE accept a download, and only on the working page (the
 * reference page: ERR_WRITE_PROTECTED); anything else, and any access
 * outside every region, is ERR_ACCESS_DENIED, and a transfer is never split
 * across regions.
 *
 * Dynamic DAQ: lists, ODTs and entries from static pools (AJ_XCP_MAX_*),
 * one event channel (0, the loop's sample), absolute ODT numbers as PIDs,
 * DWORD timestamps (1 us) on a list whose mode asks for them; an ODT is
 * refused (ERR_DAQ_CONFIG) when its entries would not fit one DTO;
 * aj_xcp_event samples the entries and
 * returns the DTO packets for the transport to send.
 *
 * What the slave never does: change what the loop runs on. A download and a
 * page switch set event bits (aj_xcp_take_events); the application applies
 * them between two samples, after the loop's map rules (aj_set_map in
 * aj_loop.h), so a sample never sees half of an edit.
 */
#ifndef AJ_XCP_H
#define AJ_XCP_H

#include <stdint.h>

/* Largest command/response packet (CTO) and data packet (DTO), bytes. */
#define AJ_XCP_MAX_CTO 248u
#define AJ_XCP_MAX_DTO 248u

/* Calibration pages of segment 0. */
#define AJ_XCP_PAGE_WORKING 0u   /* RAM: what a download writes */
#define AJ_XCP_PAGE_REFERENCE 1u /* const: the generated map */

/* Region flags. */
#define AJ_XCP_WRITABLE 0x01u /* calibration data: downloads accepted on the working page */

/* Event bits of aj_xcp_take_events. */
#define AJ_XCP_EVENT_WRITTEN 0x01u      /* a download changed the working page */
#define AJ_XCP_EVENT_ECU_PAGE 0x02u     /* SET_CAL_PAGE changed the page the ECU should run on */
#define AJ_XCP_EVENT_CONNECTED 0x04u    /* CONNECT */
#define AJ_XCP_EVENT_DISCONNECTED 0x08u /* DISCONNECT */

/* Packet identifiers and error codes (XCP 1.x). */
#define AJ_XCP_PID_RES 0xFFu
#define AJ_XCP_PID_ERR 0xFEu
#define AJ_XCP_ERR_CMD_SYNCH 0x00u
#define AJ_XCP_ERR_DAQ_ACTIVE 0x11u
#define AJ_XCP_ERR_CMD_UNKNOWN 0x20u
#define AJ_XCP_ERR_CMD_SYNTAX 0x21u
#define AJ_XCP_ERR_OUT_OF_RANGE 0x22u
#define AJ_XCP_ERR_WRITE_PROTECTED 0x23u
#define AJ_XCP_ERR_ACCESS_DENIED 0x24u
#define AJ_XCP_ERR_PAGE_NOT_VALID 0x26u
#define AJ_XCP_ERR_MODE_NOT_VALID 0x27u
#define AJ_XCP_ERR_SEGMENT_NOT_VALID 0x28u
#define AJ_XCP_ERR_SEQUENCE 0x29u
#define AJ_XCP_ERR_DAQ_CONFIG 0x2Au
#define AJ_XCP_ERR_MEMORY_OVERFLOW 0x30u

typedef struct aj_xcp_region {
    uint32_t address;      /* XCP address of the first byte (extension 0) */
    uint32_t size;         /* bytes */
    uint8_t *working;      /* page 0 bytes (RAM), or NULL for read-only memory */
    const uint8_t *ref;    /* page 1 bytes (const), or NULL: the working bytes on both pages */
    uint32_t flags;        /* AJ_XCP_WRITABLE */
} aj_xcp_region_t;

/* Dynamic DAQ pools (all lists together), and the one event channel: the
 * loop's sample (aj_xcp_event after every aj_step). */
#define AJ_XCP_MAX_DAQ 4u
#define AJ_XCP_MAX_ODT 32u
#define AJ_XCP_MAX_ENTRIES 256u
#define AJ_XCP_EVENTS 1u
#define AJ_XCP_TIMESTAMP_BYTES 4u /* DWORD, 1 us per tick, on the first ODT of a list with timestamps */

typedef struct aj_xcp_entry {
    uint32_t address;
    uint32_t size; /* bytes */
} aj_xcp_entry_t;

typedef struct aj_xcp_odt {
    uint16_t first_entry;
    uint16_t n_entries;
} aj_xcp_odt_t;

typedef struct aj_xcp_daq {
    uint16_t first_odt; /* absolute ODT number of its first ODT: the PID of its first DTO */
    uint16_t n_odt;
    uint16_t event;
    uint16_t prescaler;
    uint16_t count;     /* events since the last sample, for the prescaler */
    uint8_t mode;       /* 0x10: timestamp */
    uint8_t selected;   /* by START_STOP_DAQ_LIST(select), for START_STOP_SYNCH */
    uint8_t running;
} aj_xcp_daq_t;

typedef struct aj_xcp {
    const aj_xcp_region_t *regions; /* the address map, caller's storage */
    uint32_t n_regions;
    uint32_t epk_address; /* XCP address and length of the EPK string (GET_ID type 5) */
    uint32_t epk_length;
    uint32_t mta;         /* memory transfer address */
    uint32_t events;      /* AJ_XCP_EVENT_* not yet taken */
    uint8_t connected;
    uint8_t ecu_page;     /* page the ECU should run on */
    uint8_t xcp_page;     /* page uploads read and downloads address */
    /* DAQ: lists, ODTs, entries; the allocation stage (0 freed, 1 lists, 2 ODTs, 3 entries); the DAQ
     * pointer of WRITE_DAQ. */
    uint16_t n_daq;
    uint16_t n_odt;
    uint16_t n_entries;
    uint8_t alloc;
    uint8_t ptr_valid;
    uint16_t ptr_daq;
    uint16_t ptr_entry;   /* absolute entry index */
    uint16_t ptr_end;     /* one past the ODT's last entry */
    uint16_t ptr_first;   /* the ODT's first entry */
    uint16_t ptr_head;    /* bytes before the entries in its DTO: the PID, a timestamp on a list's first ODT */
    aj_xcp_daq_t daq[AJ_XCP_MAX_DAQ];
    aj_xcp_odt_t odt[AJ_XCP_MAX_ODT];
    aj_xcp_entry_t entry[AJ_XCP_MAX_ENTRIES];
} aj_xcp_t;

/* Initialise x (disconnected, both pages the working page) for the address
 * map regions[0..n-1]; the EPK string lies at epk_address, epk_length bytes. */
void aj_xcp_init(aj_xcp_t *x, const aj_xcp_region_t *regions, uint32_t n_regions, uint32_t epk_address,
                 uint32_t epk_length);

/* One command packet cmd[0..len-1] in; the response packet written to
 * res[0..AJ_XCP_MAX_CTO-1]. Returns the response length in bytes, 0 for
 * none (any command but CONNECT while disconnected, as the standard says). */
uint32_t aj_xcp_command(aj_xcp_t *x, const uint8_t *cmd, uint32_t len, uint8_t *res);

/* The AJ_XCP_EVENT_* bits since the last call, cleared. */
uint32_t aj_xcp_take_events(aj_xcp_t *x);

/* Event channel `event` occurred at `timestamp` (us): the DTO packets of
 * every running DAQ list on it (the prescaler's turn), sampled now, written
 * one after the other to buf[0..cap-1], the length of each to lengths[]
 * (at most max_packets). Returns the number of packets; what does not fit
 * is not sent (no partial packet). */
uint32_t aj_xcp_event(aj_xcp_t *x, uint16_t event, uint32_t timestamp, uint8_t *buf, uint32_t cap,
                      uint16_t *lengths, uint32_t max_packets);

/* A DAQ list is running. */
uint32_t aj_xcp_daq_running(const aj_xcp_t *x);

#endif /* AJ_XCP_H */
