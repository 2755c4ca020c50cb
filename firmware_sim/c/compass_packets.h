/*
 * compass_packets.h - the compass GATT streams' byte packing (protocol/PROTOCOL.md) and the
 * heading FIFO (docs/algorithm.md §8): eight headings in 0.1 degree -> one 16-byte
 * compass_data packet. The packers are pure; the FIFO's state is the caller-owned
 * compass_fifo_t.
 */
#ifndef COMPASS_PACKETS_H
#define COMPASS_PACKETS_H

#ifdef USE_COMPASS

#include "compass_types.h"

#ifdef __cplusplus
extern "C" {
#endif

#define COMPASS_FIFO_LEN 8         /* headings per compass_data packet */
#define COMPASS_HEADING_PACKET_LEN 16
#define COMPASS_RAW_HEADER_LEN 2   /* compass_raw: u16 counter low bits */
#define COMPASS_RAW_RECORD_LEN 18  /* 9 x i16 */
#define COMPASS_ACCEL_HEADER_LEN 4 /* compass_accel: u32 counter */
#define COMPASS_ACCEL_RECORD_LEN 6 /* 3 x i16 */
#define COMPASS_HEADING_INVALID 0x0FFFu /* compass_data: no valid heading */

/* Members are private: use the functions. */
typedef struct {
    uint16_t decideg[COMPASS_FIFO_LEN];
    uint32_t first_counter; /* sample counter of decideg[0] */
    uint8_t n;              /* headings in the FIFO */
} compass_fifo_t;

/* compass_data: 8 headings in 0.1 degree (values > 3599 other than 0xFFF are sent as 0xFFF). */
void compass_pack_heading_packet(const uint16_t decideg[COMPASS_FIFO_LEN], uint32_t first_counter,
                                 uint8_t out[COMPASS_HEADING_PACKET_LEN]);
/* Empty. */
void compass_fifo_init(compass_fifo_t *f);
/* Push the heading of sample `counter`; when it is the 8th, pack the FIFO into packet, empty
 * it and return 1; else return 0 (packet untouched). Inline: it runs every sample. */
static inline int compass_fifo_update(compass_fifo_t *f, uint16_t decideg, uint32_t counter,
                                      uint8_t packet[COMPASS_HEADING_PACKET_LEN])
{
    if (f->n == 0u) {
        f->first_counter = counter;
    }
    f->decideg[f->n++] = decideg;
    if (f->n < COMPASS_FIFO_LEN) {
        return 0;
    }
    compass_pack_heading_packet(f->decideg, f->first_counter, packet);
    f->n = 0;
    return 1;
}
/* A heading in [0, 360) degrees to 0.1 degree, rounded, 0..3599. */
static inline uint16_t compass_heading_decideg(float heading_deg)
{
    uint16_t decideg = (uint16_t)(heading_deg * 10.0f + 0.5f);
    return decideg >= 3600u ? 0u : decideg;
}

/* compass_raw: n records of 9 int16; returns bytes written, 0 if n == 0 or it does not fit. */
size_t compass_pack_raw_frame(uint16_t first_counter_lo, const int16_t *records, size_t n,
                              uint8_t *out, size_t out_len);
/* compass_accel: n records of 3 int16; returns bytes written, 0 if n == 0 or it does not fit. */
size_t compass_pack_accel_frame(uint32_t first_counter, const int16_t *records, size_t n,
                                uint8_t *out, size_t out_len);
/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0. */
uint16_t compass_crc16(const uint8_t *data, size_t len);

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_PACKETS_H */
