/* AUTOSAR E2E Profile 5 for the HOAP-3 HIL contract; see e2e.h. */
#include "e2e.h"

static uint16_t crc16_update(uint16_t crc, uint8_t byte)
{
    int i;
    crc ^= (uint16_t)((uint16_t)byte << 8);
    for (i = 0; i < 8; i++) {
        crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

uint16_t e2e_crc(const uint8_t *payload, size_t len, uint16_t data_id)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    for (i = 2; i < len; i++) {
        crc = crc16_update(crc, payload[i]);
    }
    crc = crc16_update(crc, (uint8_t)(data_id & 0xFFu));
    crc = crc16_update(crc, (uint8_t)(data_id >> 8));
    return crc;
}

void e2e_protect(uint8_t *payload, size_t len, uint16_t data_id, uint8_t counter)
{
    uint16_t crc;
    payload[2] = counter;
    crc = e2e_crc(payload, len, data_id);
    payload[0] = (uint8_t)(crc & 0xFFu);
    payload[1] = (uint8_t)(crc >> 8);
}

void e2e_rx_reset(struct e2e_rx *rx)
{
    rx->has_last = 0;
    rx->last = 0;
    rx->has_back = 0;
    rx->back = 0;
    rx->lost_last = 0;
}

enum e2e_verdict e2e_rx_check(struct e2e_rx *rx, const uint8_t *payload, size_t len,
                              size_t expected_len, uint16_t data_id)
{
    uint8_t cnt;
    uint16_t crc;
    rx->lost_last = 0;
    if (len != expected_len || len < 3) {
        return E2E_BAD_LENGTH;
    }
    crc = (uint16_t)(payload[0] | ((uint16_t)payload[1] << 8));
    if (e2e_crc(payload, len, data_id) != crc) {
        return E2E_CORRUPTED;
    }
    cnt = payload[2];
    if (rx->has_last) {
        uint8_t d = (uint8_t)(cnt - rx->last);
        if (d == 0) {
            return E2E_REPEATED;
        }
        if (d >= 128) {
            /* two consecutive frames behind, one apart: the sender restarted */
            if (!rx->has_back || (uint8_t)(cnt - rx->back) != 1) {
                rx->has_back = 1;
                rx->back = cnt;
                return E2E_REORDERED;
            }
        } else {
            rx->lost_last = (uint8_t)(d - 1);
        }
    }
    rx->has_last = 1;
    rx->last = cnt;
    rx->has_back = 0;
    return E2E_OK;
}

const char *e2e_verdict_name(enum e2e_verdict v)
{
    switch (v) {
    case E2E_OK:
        return "ok";
    case E2E_BAD_LENGTH:
        return "bad_length";
    case E2E_CORRUPTED:
        return "corrupted";
    case E2E_REPEATED:
        return "repeated";
    case E2E_REORDERED:
        return "reordered";
    }
    return "?";
}
