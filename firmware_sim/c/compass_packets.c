/*
 * compass_packets.c - byte packing of the compass GATT streams (protocol/PROTOCOL.md), the
 * CRC-16/CCITT-FALSE and the heading FIFO (docs/algorithm.md §8). The packers are pure,
 * little-endian and callable from any context; the FIFO works on the caller's compass_fifo_t.
 */
#include "compass_packets.h"

#ifdef USE_COMPASS

#include <string.h>

static void put_u16(uint8_t *out, uint16_t v)
{
    out[0] = (uint8_t)(v & 0xFFu);
    out[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *out, uint32_t v)
{
    out[0] = (uint8_t)(v & 0xFFu);
    out[1] = (uint8_t)((v >> 8) & 0xFFu);
    out[2] = (uint8_t)((v >> 16) & 0xFFu);
    out[3] = (uint8_t)(v >> 24);
}

void compass_pack_heading_packet(const uint16_t decideg[COMPASS_FIFO_LEN], uint32_t first_counter,
                                 uint8_t out[COMPASS_HEADING_PACKET_LEN])
{
    unsigned i;
    if (decideg == NULL || out == NULL) {
        return;
    }
    for (i = 0; i < COMPASS_FIFO_LEN; i++) {
        uint16_t heading = decideg[i];
        uint16_t nibble = (uint16_t)((first_counter >> (4u * i)) & 0xFu);
        if (heading > 3599u) {
            heading = COMPASS_HEADING_INVALID;
        }
        put_u16(&out[2u * i], (uint16_t)(heading | (uint16_t)(nibble << 12)));
    }
}

void compass_fifo_init(compass_fifo_t *f)
{
    memset(f, 0, sizeof(*f));
}

/* The records after a header_len-byte header (the caller writes the header): n records of
 * record_len bytes, each little-endian i16 values. Returns the frame length, 0 if it does not fit
 * out_len (or n is 0 or absurd). */
static size_t pack_records(const int16_t *records, size_t n, size_t header_len, size_t record_len,
                           uint8_t *out, size_t out_len)
{
    size_t k, need;
    if (records == NULL || out == NULL || n == 0u || n > (SIZE_MAX - header_len) / record_len) {
        return 0u;
    }
    need = header_len + n * record_len;
    if (out_len < need) {
        return 0u;
    }
    for (k = 0; k < n * (record_len / 2u); k++) {
        put_u16(&out[header_len + 2u * k], (uint16_t)records[k]);
    }
    return need;
}

size_t compass_pack_raw_frame(uint16_t first_counter_lo, const int16_t *records, size_t n,
                              uint8_t *out, size_t out_len)
{
    size_t len = pack_records(records, n, COMPASS_RAW_HEADER_LEN, COMPASS_RAW_RECORD_LEN, out,
                              out_len);
    if (len != 0u) {
        put_u16(out, first_counter_lo);
    }
    return len;
}

size_t compass_pack_accel_frame(uint32_t first_counter, const int16_t *records, size_t n,
                                uint8_t *out, size_t out_len)
{
    size_t len = pack_records(records, n, COMPASS_ACCEL_HEADER_LEN, COMPASS_ACCEL_RECORD_LEN, out,
                              out_len);
    if (len != 0u) {
        put_u32(out, first_counter);
    }
    return len;
}

uint16_t compass_crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    unsigned bit;
    if (data == NULL) {
        return crc;
    }
    for (i = 0; i < len; i++) {
        crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)data[i] << 8));
        for (bit = 0; bit < 8u; bit++) {
            if ((crc & 0x8000u) != 0u) {
                crc = (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u);
            } else {
                crc = (uint16_t)(crc << 1);
            }
        }
    }
    return crc;
}

#else  /* !USE_COMPASS */
typedef int compass_packets_is_empty_without_use_compass;
#endif /* USE_COMPASS */
