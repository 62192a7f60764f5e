/*
 * The optosphere link protocol, version 1: encoder and streaming decoder (docs/link.md).
 * C99, no heap, no mutable globals (one const table), no I/O.
 */
#include "osp_link.h"

#include <string.h>

/* CRC-32C, reflected polynomial 0x82F63B78, one table lookup per byte (1 KB of flash: on a
 * Cortex-M4 about 6 cycles a byte, ~0.6 k cycles for an 8-sensor frame). */
static const uint32_t crc_table[256] = {
    0x00000000u, 0xF26B8303u, 0xE13B70F7u, 0x1350F3F4u, 0xC79A971Fu, 0x35F1141Cu,
    0x26A1E7E8u, 0xD4CA64EBu, 0x8AD958CFu, 0x78B2DBCCu, 0x6BE22838u, 0x9989AB3Bu,
    0x4D43CFD0u, 0xBF284CD3u, 0xAC78BF27u, 0x5E133C24u, 0x105EC76Fu, 0xE235446Cu,
    0xF165B798u, 0x030E349Bu, 0xD7C45070u, 0x25AFD373u, 0x36FF2087u, 0xC494A384u,
    0x9A879FA0u, 0x68EC1CA3u, 0x7BBCEF57u, 0x89D76C54u, 0x5D1D08BFu, 0xAF768BBCu,
    0xBC267848u, 0x4E4DFB4Bu, 0x20BD8EDEu, 0xD2D60DDDu, 0xC186FE29u, 0x33ED7D2Au,
    0xE72719C1u, 0x154C9AC2u, 0x061C6936u, 0xF477EA35u, 0xAA64D611u, 0x580F5512u,
    0x4B5FA6E6u, 0xB93425E5u, 0x6DFE410Eu, 0x9F95C20Du, 0x8CC531F9u, 0x7EAEB2FAu,
    0x30E349B1u, 0xC288CAB2u, 0xD1D83946u, 0x23B3BA45u, 0xF779DEAEu, 0x05125DADu,
    0x1642AE59u, 0xE4292D5Au, 0xBA3A117Eu, 0x4851927Du, 0x5B016189u, 0xA96AE28Au,
    0x7DA08661u, 0x8FCB0562u, 0x9C9BF696u, 0x6EF07595u, 0x417B1DBCu, 0xB3109EBFu,
    0xA0406D4Bu, 0x522BEE48u, 0x86E18AA3u, 0x748A09A0u, 0x67DAFA54u, 0x95B17957u,
    0xCBA24573u, 0x39C9C670u, 0x2A993584u, 0xD8F2B687u, 0x0C38D26Cu, 0xFE53516Fu,
    0xED03A29Bu, 0x1F682198u, 0x5125DAD3u, 0xA34E59D0u, 0xB01EAA24u, 0x42752927u,
    0x96BF4DCCu, 0x64D4CECFu, 0x77843D3Bu, 0x85EFBE38u, 0xDBFC821Cu, 0x2997011Fu,
    0x3AC7F2EBu, 0xC8AC71E8u, 0x1C661503u, 0xEE0D9600u, 0xFD5D65F4u, 0x0F36E6F7u,
    0x61C69362u, 0x93AD1061u, 0x80FDE395u, 0x72966096u, 0xA65C047Du, 0x5437877Eu,
    0x4767748Au, 0xB50CF789u, 0xEB1FCBADu, 0x197448AEu, 0x0A24BB5Au, 0xF84F3859u,
    0x2C855CB2u, 0xDEEEDFB1u, 0xCDBE2C45u, 0x3FD5AF46u, 0x7198540Du, 0x83F3D70Eu,
    0x90A324FAu, 0x62C8A7F9u, 0xB602C312u, 0x44694011u, 0x5739B3E5u, 0xA55230E6u,
    0xFB410CC2u, 0x092A8FC1u, 0x1A7A7C35u, 0xE811FF36u, 0x3CDB9BDDu, 0xCEB018DEu,
    0xDDE0EB2Au, 0x2F8B6829u, 0x82F63B78u, 0x709DB87Bu, 0x63CD4B8Fu, 0x91A6C88Cu,
    0x456CAC67u, 0xB7072F64u, 0xA457DC90u, 0x563C5F93u, 0x082F63B7u, 0xFA44E0B4u,
    0xE9141340u, 0x1B7F9043u, 0xCFB5F4A8u, 0x3DDE77ABu, 0x2E8E845Fu, 0xDCE5075Cu,
    0x92A8FC17u, 0x60C37F14u, 0x73938CE0u, 0x81F80FE3u, 0x55326B08u, 0xA759E80Bu,
    0xB4091BFFu, 0x466298FCu, 0x1871A4D8u, 0xEA1A27DBu, 0xF94AD42Fu, 0x0B21572Cu,
    0xDFEB33C7u, 0x2D80B0C4u, 0x3ED04330u, 0xCCBBC033u, 0xA24BB5A6u, 0x502036A5u,
    0x4370C551u, 0xB11B4652u, 0x65D122B9u, 0x97BAA1BAu, 0x84EA524Eu, 0x7681D14Du,
    0x2892ED69u, 0xDAF96E6Au, 0xC9A99D9Eu, 0x3BC21E9Du, 0xEF087A76u, 0x1D63F975u,
    0x0E330A81u, 0xFC588982u, 0xB21572C9u, 0x407EF1CAu, 0x532E023Eu, 0xA145813Du,
    0x758FE5D6u, 0x87E466D5u, 0x94B49521u, 0x66DF1622u, 0x38CC2A06u, 0xCAA7A905u,
    0xD9F75AF1u, 0x2B9CD9F2u, 0xFF56BD19u, 0x0D3D3E1Au, 0x1E6DCDEEu, 0xEC064EEDu,
    0xC38D26C4u, 0x31E6A5C7u, 0x22B65633u, 0xD0DDD530u, 0x0417B1DBu, 0xF67C32D8u,
    0xE52CC12Cu, 0x1747422Fu, 0x49547E0Bu, 0xBB3FFD08u, 0xA86F0EFCu, 0x5A048DFFu,
    0x8ECEE914u, 0x7CA56A17u, 0x6FF599E3u, 0x9D9E1AE0u, 0xD3D3E1ABu, 0x21B862A8u,
    0x32E8915Cu, 0xC083125Fu, 0x144976B4u, 0xE622F5B7u, 0xF5720643u, 0x07198540u,
    0x590AB964u, 0xAB613A67u, 0xB831C993u, 0x4A5A4A90u, 0x9E902E7Bu, 0x6CFBAD78u,
    0x7FAB5E8Cu, 0x8DC0DD8Fu, 0xE330A81Au, 0x115B2B19u, 0x020BD8EDu, 0xF0605BEEu,
    0x24AA3F05u, 0xD6C1BC06u, 0xC5914FF2u, 0x37FACCF1u, 0x69E9F0D5u, 0x9B8273D6u,
    0x88D28022u, 0x7AB90321u, 0xAE7367CAu, 0x5C18E4C9u, 0x4F48173Du, 0xBD23943Eu,
    0xF36E6F75u, 0x0105EC76u, 0x12551F82u, 0xE03E9C81u, 0x34F4F86Au, 0xC69F7B69u,
    0xD5CF889Du, 0x27A40B9Eu, 0x79B737BAu, 0x8BDCB4B9u, 0x988C474Du, 0x6AE7C44Eu,
    0xBE2DA0A5u, 0x4C4623A6u, 0x5F16D052u, 0xAD7D5351u
};

uint32_t osp_link_crc32c(uint32_t crc, const uint8_t *p, size_t n)
{
    size_t i;
    crc = ~crc;
    for (i = 0; i < n; i++) crc = (crc >> 8) ^ crc_table[(crc ^ p[i]) & 0xFFu];
    return ~crc;
}

uint32_t osp_link_layout_id(const char *const *names, int n)
{
    static const uint8_t nl = (uint8_t)'\n';
    uint32_t crc = 0;
    int i;
    for (i = 0; i < n; i++) {
        crc = osp_link_crc32c(crc, (const uint8_t *)names[i], strlen(names[i]));
        crc = osp_link_crc32c(crc, &nl, 1);
    }
    return crc == 0 ? 1u : crc;
}

/* ---------------------------------------------------------------- encoding */

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)((v >> 24) & 0xFFu);
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* COBS-encode raw[0..n) into out (room for n + n/254 + 2 checked by the caller), append the
 * 0x00 delimiter; returns the bytes written. */
static size_t cobs_frame(const uint8_t *raw, size_t n, uint8_t *out)
{
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    for (i = 0; i < n; i++) {
        if (raw[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = raw[i];
            code++;
            if (code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out[o++] = 0;
    return o;
}

/* Append the CRC to raw[0..n) (room for 4 more) and frame it. */
static size_t finish(uint8_t *raw, size_t n, uint8_t *out, size_t cap)
{
    size_t need = n + 4 + (n + 4) / 254 + 2;
    if (cap < need) return 0;
    put_u32(raw + n, osp_link_crc32c(0, raw, n));
    return cobs_frame(raw, n + 4, out);
}

size_t osp_link_encode_header(const osp_link_header *h, uint8_t *out, size_t cap)
{
    uint8_t raw[OSP_LINK_HEADER_LEN + 4];
    if (h == NULL || out == NULL || h->n_sensors == 0 || h->version > 15) return 0;
    raw[0] = (uint8_t)((h->version << 4) | OSP_LINK_TYPE_HEADER);
    raw[1] = h->n_sensors;
    raw[2] = h->flags;
    raw[3] = 0;
    put_u32(raw + 4, h->rate_mhz);
    put_u32(raw + 8, h->layout_id);
    put_u32(raw + 12, h->boot_id);
    put_u32(raw + 16, h->next_seq);
    return finish(raw, OSP_LINK_HEADER_LEN, out, cap);
}

size_t osp_link_encode_data(const osp_link_data *d, uint8_t *out, size_t cap)
{
    uint8_t raw[OSP_LINK_MAX_PAYLOAD + 4];
    int i;
    uint8_t *p;
    if (d == NULL || out == NULL || d->n_sensors == 0) return 0;
#if OSP_LINK_MAX_SENSORS < 255
    if (d->n_sensors > OSP_LINK_MAX_SENSORS) return 0;
#endif
    raw[0] = (uint8_t)((OSP_LINK_VERSION << 4) | OSP_LINK_TYPE_DATA);
    raw[1] = d->n_sensors;
    put_u32(raw + 2, d->seq);
    put_u32(raw + 6, d->t_us);
    p = raw + 10;
    for (i = 0; i < d->n_sensors; i++, p += OSP_LINK_SENSOR_LEN) {
        put_u32(p, d->s[i].dx_total);
        put_u32(p + 4, d->s[i].dy_total);
        p[8] = d->s[i].squal;
        p[9] = d->s[i].status;
    }
    return finish(raw, (size_t)OSP_LINK_DATA_LEN(d->n_sensors), out, cap);
}

/* ---------------------------------------------------------------- decoding */

void osp_link_decoder_init(osp_link_decoder *d)
{
    memset(d, 0, sizeof *d);
}

/* Decode buf[0..len) in place (the output never overtakes the input); returns the decoded
 * length, or -1 if it is not a COBS frame. */
static long cobs_decode(uint8_t *buf, size_t len)
{
    size_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = buf[i++];
        size_t k = (size_t)code - 1u;
        if (code == 0 || k > len - i) return -1;
        memmove(buf + o, buf + i, k);
        o += k;
        i += k;
        if (code != 0xFF && i < len) buf[o++] = 0;
    }
    return (long)o;
}

static int error(osp_link_decoder *d, int ev)
{
    osp_link_stats *s = &d->stats;
    switch (ev) {
    case OSP_LINK_ERR_CRC: s->crc_errors++; break;
    case OSP_LINK_ERR_COBS: s->cobs_errors++; break;
    case OSP_LINK_ERR_FORMAT: s->format_errors++; break;
    case OSP_LINK_ERR_OVERFLOW: s->overflows++; break;
    default: s->version_errors++; break;
    }
    s->resyncs++;
    return ev;
}

/* A complete stretch of bytes between delimiters: the frame, or why not. */
static int complete(osp_link_decoder *d)
{
    long m = cobs_decode(d->buf, d->len);
    size_t n;
    uint8_t *p = d->buf;
    uint8_t version, type;
    d->len = 0;
    if (m < 0) return error(d, OSP_LINK_ERR_COBS);
    n = (size_t)m;
    /* A frame has at least a type byte and the CRC; shorter stretches (cut frames, noise) are
     * refused before the CRC (an empty payload's CRC would match by construction). */
    if (n < 2 + 4) return error(d, OSP_LINK_ERR_FORMAT);
    if (osp_link_crc32c(0, p, n - 4) != get_u32(p + n - 4)) return error(d, OSP_LINK_ERR_CRC);
    n -= 4;
    version = (uint8_t)(p[0] >> 4);
    type = (uint8_t)(p[0] & 0x0Fu);
    if (version != OSP_LINK_VERSION) {
        d->version = version;
        return error(d, OSP_LINK_ERR_VERSION);
    }
    if (type == OSP_LINK_TYPE_HEADER) {
        osp_link_header *h = &d->header;
        if (n != OSP_LINK_HEADER_LEN || p[1] == 0) return error(d, OSP_LINK_ERR_FORMAT);
        h->version = version;
        h->n_sensors = p[1];
        h->flags = p[2];
        h->rate_mhz = get_u32(p + 4);
        h->layout_id = get_u32(p + 8);
        h->boot_id = get_u32(p + 12);
        h->next_seq = get_u32(p + 16);
        d->stats.headers++;
        return OSP_LINK_HEADER;
    }
    if (type == OSP_LINK_TYPE_DATA) {
        osp_link_data *f = &d->data;
        int i, ns = p[1];
        const uint8_t *q = p + 10;
        if (ns == 0 || ns > OSP_LINK_MAX_SENSORS || n != (size_t)OSP_LINK_DATA_LEN(ns))
            return error(d, OSP_LINK_ERR_FORMAT);
        f->n_sensors = (uint8_t)ns;
        f->seq = get_u32(p + 2);
        f->t_us = get_u32(p + 6);
        for (i = 0; i < ns; i++, q += OSP_LINK_SENSOR_LEN) {
            f->s[i].dx_total = get_u32(q);
            f->s[i].dy_total = get_u32(q + 4);
            f->s[i].squal = q[8];
            f->s[i].status = q[9];
        }
        d->stats.data++;
        return OSP_LINK_DATA;
    }
    return error(d, OSP_LINK_ERR_FORMAT);
}

/* One byte, not counted in stats.bytes (the callers count). */
static int step(osp_link_decoder *d, uint8_t byte)
{
    if (byte == 0) {
        if (d->discarding) {
            d->discarding = 0;
            d->len = 0;
            return error(d, OSP_LINK_ERR_OVERFLOW);
        }
        if (d->len == 0) return OSP_LINK_NONE; /* repeated delimiters are allowed */
        return complete(d);
    }
    if (d->discarding) return OSP_LINK_NONE;
    if (d->len >= sizeof d->buf - 1) { /* no frame is this long: drop until the next delimiter */
        d->discarding = 1;
        d->len = 0;
        return OSP_LINK_NONE;
    }
    d->buf[d->len++] = byte;
    return OSP_LINK_NONE;
}

int osp_link_decode_byte(osp_link_decoder *d, uint8_t byte)
{
    d->stats.bytes++;
    return step(d, byte);
}

size_t osp_link_decode(osp_link_decoder *d, const uint8_t *in, size_t n, int *event)
{
    size_t i;
    *event = OSP_LINK_NONE;
    for (i = 0; i < n; i++) {
        uint8_t b = in[i];
        /* The fast path: a byte inside a frame. */
        if (b != 0 && !d->discarding && d->len < sizeof d->buf - 1) {
            d->buf[d->len++] = b;
            continue;
        }
        *event = step(d, b);
        if (*event != OSP_LINK_NONE) {
            i++;
            break;
        }
    }
    d->stats.bytes += (uint32_t)i;
    return i;
}
