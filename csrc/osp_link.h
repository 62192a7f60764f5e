/**
 * @file osp_link.h
 * @brief The optosphere link protocol (version 1): frames from the instrument to the host.
 *
 * Byte by byte in docs/link.md.  In short: every frame is a payload followed by its
 * CRC-32C (little-endian), COBS-encoded, followed by one 0x00 byte.  A zero byte never
 * occurs inside an encoded frame, so a receiver that lost its place resynchronises at the
 * next zero, whatever it was fed.  Two payloads:
 *
 * - a **header** (protocol version, number of sensors, nominal frame rate, layout
 *   identifier, boot identifier, next sequence number), sent at start and periodically;
 * - a **data** frame: sequence number, sensor-side timestamp (us, wrapping), and per sensor
 *   the running totals of dx and dy (wrapping 32-bit counters: the host differences them
 *   modulo 2^32, so a lost frame costs time resolution but no rotation), surface quality
 *   and status bits.
 *
 * Rules as for the core: C99, no heap, no globals, no I/O, prefix `osp_link_`.  The encoder
 * is what firmware calls; the decoder is streaming (a byte or a buffer at a time) and takes
 * any input: it never reads or writes outside its struct and the caller's buffers, and
 * accepts a frame only if its COBS structure, length, type and CRC are all right.
 */
#ifndef OSP_LINK_H
#define OSP_LINK_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/** Protocol version this library speaks (the high nibble of every payload's first byte). */
#define OSP_LINK_VERSION 1

/** Most sensors a data frame may carry here; sets the size of the structs below. */
#ifndef OSP_LINK_MAX_SENSORS
#define OSP_LINK_MAX_SENSORS 32
#endif
#if OSP_LINK_MAX_SENSORS < 1 || OSP_LINK_MAX_SENSORS > 255
#error "OSP_LINK_MAX_SENSORS must be between 1 and 255"
#endif

/** Payload types (low nibble of byte 0). */
#define OSP_LINK_TYPE_HEADER 1
#define OSP_LINK_TYPE_DATA 2

/** Payload lengths, bytes, without the 4-byte CRC. */
#define OSP_LINK_HEADER_LEN 20
#define OSP_LINK_DATA_LEN(n_sensors) (10 + 10 * (n_sensors))
#define OSP_LINK_SENSOR_LEN 10
#define OSP_LINK_MAX_PAYLOAD OSP_LINK_DATA_LEN(OSP_LINK_MAX_SENSORS)
/** Longest frame on the wire: payload + CRC, COBS overhead (one byte per 254 and one), the delimiter. */
#define OSP_LINK_MAX_FRAME (OSP_LINK_MAX_PAYLOAD + 4 + (OSP_LINK_MAX_PAYLOAD + 4) / 254 + 2)

/** Status bits of one sensor in a data frame. */
#define OSP_LINK_ST_VALID 0x01u     /**< a valid reading this interval; its counts are in the totals */
#define OSP_LINK_ST_LIFT 0x02u      /**< surface lost (lifted, too far): no valid reading */
#define OSP_LINK_ST_OVERFLOW 0x04u  /**< the sensor's motion register overflowed: counts lost */
#define OSP_LINK_ST_NO_SENSOR 0x08u /**< the sensor does not answer (bus error, wrong product id) */
#define OSP_LINK_ST_SQUAL 0x10u     /**< the squal byte is the sensor's surface quality */

/** Header flags. */
#define OSP_LINK_HF_SQUAL 0x01u /**< the sensors report surface quality */

/** What the decoder reports for each byte it is fed. */
enum {
    OSP_LINK_NONE = 0,          /**< nothing complete yet */
    OSP_LINK_HEADER = 1,        /**< a header frame: in decoder.header */
    OSP_LINK_DATA = 2,          /**< a data frame: in decoder.data */
    OSP_LINK_ERR_CRC = -1,      /**< a frame whose CRC does not match: dropped */
    OSP_LINK_ERR_COBS = -2,     /**< bytes between delimiters that are no COBS frame: dropped */
    OSP_LINK_ERR_FORMAT = -3,   /**< CRC right but type or length wrong (or too many sensors): dropped */
    OSP_LINK_ERR_OVERFLOW = -4, /**< more bytes without a delimiter than any frame has: dropped */
    OSP_LINK_ERR_VERSION = -5   /**< a whole frame of another protocol version: decoder.version has it */
};

/** A header frame. */
typedef struct {
    uint8_t version;     /**< protocol version (OSP_LINK_VERSION when encoding) */
    uint8_t n_sensors;   /**< sensors in every data frame, 1..255 */
    uint8_t flags;       /**< OSP_LINK_HF_* */
    uint32_t rate_mhz;   /**< nominal data frame rate, millihertz (8 kHz = 8000000) */
    uint32_t layout_id;  /**< osp_link_layout_id() of the sensor names in frame order; 0 = not set */
    uint32_t boot_id;    /**< differs after every reset of the instrument (totals and seq restart) */
    uint32_t next_seq;   /**< the sequence number the next data frame will have */
} osp_link_header;

/** One sensor in a data frame. */
typedef struct {
    uint32_t dx_total; /**< running total of dx counts since boot, modulo 2^32 */
    uint32_t dy_total; /**< running total of dy counts since boot, modulo 2^32 */
    uint8_t squal;     /**< surface quality (0..255) if status has OSP_LINK_ST_SQUAL */
    uint8_t status;    /**< OSP_LINK_ST_* */
} osp_link_sensor;

/** A data frame. */
typedef struct {
    uint32_t seq;      /**< data frame number since boot, modulo 2^32 (0 = the first interval after boot) */
    uint32_t t_us;     /**< sensor-side time at the end of the interval, us since boot, modulo 2^32 */
    uint8_t n_sensors; /**< 1..OSP_LINK_MAX_SENSORS */
    osp_link_sensor s[OSP_LINK_MAX_SENSORS];
} osp_link_data;

/** Decoder counters (all modulo 2^32). */
typedef struct {
    uint32_t bytes;      /**< bytes fed */
    uint32_t headers;    /**< header frames accepted */
    uint32_t data;       /**< data frames accepted */
    uint32_t crc_errors; /**< OSP_LINK_ERR_CRC */
    uint32_t cobs_errors;
    uint32_t format_errors;
    uint32_t overflows;
    uint32_t version_errors;
    uint32_t resyncs; /**< every dropped stretch of bytes (the sum of the five error counts) */
} osp_link_stats;

/** Streaming decoder state; osp_link_decoder_init() before use. About 0.8 KB with 32 sensors. */
typedef struct {
    uint8_t buf[OSP_LINK_MAX_FRAME];
    size_t len;
    int discarding; /**< overflowed: dropping bytes until the next delimiter */
    uint8_t version; /**< the version of the last OSP_LINK_ERR_VERSION frame */
    osp_link_stats stats;
    osp_link_header header; /**< the last header accepted */
    osp_link_data data;     /**< the last data frame accepted */
} osp_link_decoder;

/** CRC-32C (Castagnoli, reflected 0x82F63B78, init and final xor 0xFFFFFFFF) of p[0..n),
 *  continuing from `crc` (0 to start): osp_link_crc32c(0, "123456789", 9) = 0xE3069283. */
uint32_t osp_link_crc32c(uint32_t crc, const uint8_t *p, size_t n);

/** The layout identifier: CRC-32C of the sensor names in frame order, each followed by '\n'
 *  ("s1\ns2\n..."), with 0 (reserved: not set) replaced by 1. */
uint32_t osp_link_layout_id(const char *const *names, int n);

/** Encode a header frame into out[0..cap): the whole wire frame, COBS bytes and the
 *  delimiter.  Returns its length, or 0 if cap is too small or n_sensors is 0 (nothing written
 *  then).  The version byte written is h->version (OSP_LINK_VERSION for this protocol). */
size_t osp_link_encode_header(const osp_link_header *h, uint8_t *out, size_t cap);

/** Encode a data frame (d->n_sensors sensors) into out[0..cap); as osp_link_encode_header. */
size_t osp_link_encode_data(const osp_link_data *d, uint8_t *out, size_t cap);

/** Start (or restart, dropping a partial frame) a decoder. */
void osp_link_decoder_init(osp_link_decoder *d);

/** Feed one byte; returns OSP_LINK_NONE, OSP_LINK_HEADER, OSP_LINK_DATA or an OSP_LINK_ERR_*. */
int osp_link_decode_byte(osp_link_decoder *d, uint8_t byte);

/** Feed in[0..n) up to and including the first byte that completes a frame or an error;
 *  *event receives that event (OSP_LINK_NONE if all n bytes were taken without one).
 *  Returns the number of bytes taken: call again with the rest. */
size_t osp_link_decode(osp_link_decoder *d, const uint8_t *in, size_t n, int *event);

#ifdef __cplusplus
}
#endif
#endif
