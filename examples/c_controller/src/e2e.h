/*
 * AUTOSAR E2E Profile 5 as the HOAP-3 HIL contract uses it (docs/protocol.md, "E2E protection").
 *
 * Every frame starts with CRC (bytes 0-1, little-endian) and CNT (byte 2). The CRC is
 * CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR) over bytes
 * 2..length-1, then the data ID low byte, then its high byte; data ID = the 11-bit frame ID.
 * Portable C99: no operating system, no allocation.
 */
#ifndef HIL_E2E_H
#define HIL_E2E_H

#include <stddef.h>
#include <stdint.h>

/* Verdict of the receive checks, in the order the contract applies them. */
enum e2e_verdict {
    E2E_OK = 0,       /* accepted (possibly after a gap: see e2e_rx.lost_last) */
    E2E_BAD_LENGTH,   /* length differs from the DBC length */
    E2E_CORRUPTED,    /* CRC wrong */
    E2E_REPEATED,     /* same counter as the last accepted frame */
    E2E_REORDERED     /* counter behind the last accepted one (stale or reordered) */
};

/* Receive state of one frame ID. Zero-initialise (or e2e_rx_reset) before the first frame. */
struct e2e_rx {
    uint8_t has_last; /* a frame of this ID has been accepted */
    uint8_t last;     /* its counter */
    uint8_t has_back; /* the previous frame was ignored as behind */
    uint8_t back;     /* its counter */
    uint8_t lost_last; /* frames missing before the last accepted one (counter gap - 1) */
};

/* CRC of an E2E Profile 5 payload of `len` >= 3 bytes (bytes 0-1 are not covered). */
uint16_t e2e_crc(const uint8_t *payload, size_t len, uint16_t data_id);

/* Write the counter into byte 2 and the CRC into bytes 0-1 of `payload` (len >= 3). */
void e2e_protect(uint8_t *payload, size_t len, uint16_t data_id, uint8_t counter);

void e2e_rx_reset(struct e2e_rx *rx);

/*
 * Check one received frame of the ID whose state is `rx` and whose DBC length is
 * `expected_len`: length, CRC, then the counter rule of docs/protocol.md:
 *   d = (CNT - last accepted CNT) mod 256; d == 0 repeated; 1..127 accepted (d - 1 lost);
 *   >= 128 behind, ignored -- unless the previous frame of this ID was also behind and this
 *   one is exactly one after it: the sender restarted, accept and resynchronise.
 *   The first frame of an ID is always accepted.
 * Updates `rx` only for frames that pass the length and CRC checks.
 */
enum e2e_verdict e2e_rx_check(struct e2e_rx *rx, const uint8_t *payload, size_t len,
                              size_t expected_len, uint16_t data_id);

const char *e2e_verdict_name(enum e2e_verdict v);

#endif
