/* flowgru's element-wise kernels of the inference step (flowgru/fast/native.py).
 *
 * Each one does in one pass over channels-last maps what a chain of PyTorch ops does in
 * several, with the same IEEE float32 operations in the same order and PyTorch's float32 ->
 * bfloat16 rounding (to nearest, ties to even), so the outputs are the same bits. Compiled
 * without -ffast-math and with -ffp-contract=off: no reassociation, no fused multiply-adds.
 * Maps are pixel-major: pixel p, channel k at base[p * stride + k]. The pixel loop is shared
 * between `threads` threads of PyTorch's OpenMP runtime (torch.get_num_threads() of the caller).
 */
#include <stdint.h>
#include <omp.h>
#include <string.h>
#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512VL__)
#include <immintrin.h>
#define FLOWGRU_AVX512 1
#endif

typedef uint16_t bf16;

static inline float from_bf16(bf16 h) {
    uint32_t bits = (uint32_t)h << 16;
    float f;
    memcpy(&f, &bits, 4);
    return f;
}

static inline bf16 to_bf16(float f) { /* c10::BFloat16's round_to_nearest_even */
    uint32_t bits;
    memcpy(&bits, &f, 4);
    if (f != f) return (bf16)0x7FC0;
    bits += 0x7FFFu + ((bits >> 16) & 1u);
    return (bf16)(bits >> 16);
}

/* One map's `channels` (a constant where inlined) into its columns of pixels [p0, p1). */
static inline void copy_columns(const float *src, int64_t stride, int64_t channels, bf16 *out,
                                int64_t out_stride, int64_t p0, int64_t p1) {
    for (int64_t p = p0; p < p1; ++p)
        for (int64_t k = 0; k < channels; ++k)
            out[p * out_stride + k] = to_bf16(src[p * stride + k]);
}

#define CAT_BLOCK 256 /* pixels per block: their output stays in L1 while every map is copied */

#ifdef FLOWGRU_AVX512
/* to_bf16 of 16 floats: the same integer rounding, NaN to 0x7FC0. */
static inline __m256i to_bf16_x16(__m512 v) {
    __m512i bits = _mm512_castps_si512(v);
    __m512i lsb = _mm512_and_si512(_mm512_srli_epi32(bits, 16), _mm512_set1_epi32(1));
    bits = _mm512_add_epi32(bits, _mm512_add_epi32(lsb, _mm512_set1_epi32(0x7FFF)));
    bits = _mm512_srli_epi32(bits, 16);
    __mmask16 nan = _mm512_cmp_ps_mask(v, v, _CMP_UNORD_Q);
    bits = _mm512_mask_mov_epi32(bits, nan, _mm512_set1_epi32(0x7FC0));
    return _mm512_cvtepi32_epi16(bits);
}

/* One pixel's channels of every map gathered into the lanes of one vector (expanding loads),
 * rounded, and stored as one masked write of `total` <= 16 bf16 values. */
static void cat_pixels_x16(int64_t p0, int64_t p1, int32_t count, const float *const *maps,
                           const __mmask16 *lanes, const int64_t *strides, bf16 *out,
                           int64_t out_stride, __mmask16 written) {
    for (int64_t p = p0; p < p1; ++p) {
        __m512 v = _mm512_setzero_ps();
        for (int32_t m = 0; m < count; ++m)
            v = _mm512_mask_expandloadu_ps(v, lanes[m], maps[m] + p * strides[m]);
        _mm256_mask_storeu_epi16(out + p * out_stride, written, to_bf16_x16(v));
    }
}
#endif

/* out (bf16, out_stride) = [map_0 | map_1 | ...] (float32), each map's channels in turn:
 * torch.cat(maps, dim=1).to(torch.bfloat16). */
void flowgru_cat_to_bf16(int32_t threads, int64_t pixels, int32_t count, const float *const *maps,
                         const int64_t *channels, const int64_t *strides, bf16 *out,
                         int64_t out_stride) {
    int64_t total = 0;
    for (int32_t m = 0; m < count; ++m) total += channels[m];
#ifdef FLOWGRU_AVX512
    if (total <= 16 && count <= 16) {
        __mmask16 lanes[16];
        int64_t offset = 0;
        for (int32_t m = 0; m < count; ++m) {
            lanes[m] = (__mmask16)(((1u << channels[m]) - 1u) << offset);
            offset += channels[m];
        }
        __mmask16 written = (__mmask16)((1u << total) - 1u);
#pragma omp parallel num_threads(threads)
        {
            int n = omp_get_num_threads(), i = omp_get_thread_num();
            int64_t p0 = pixels * i / n, p1 = pixels * (i + 1) / n;
            cat_pixels_x16(p0, p1, count, maps, lanes, strides, out, out_stride, written);
        }
        return;
    }
#endif
    int64_t blocks = (pixels + CAT_BLOCK - 1) / CAT_BLOCK;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t b = 0; b < blocks; ++b) {
        int64_t p0 = b * CAT_BLOCK, p1 = p0 + CAT_BLOCK < pixels ? p0 + CAT_BLOCK : pixels;
        bf16 *o = out;
        for (int32_t m = 0; m < count; ++m) {
            const float *src = maps[m];
            int64_t c = channels[m], s = strides[m];
            switch (c) { /* the channel counts of small maps as constants: unrolled loops */
            case 1: copy_columns(src, s, 1, o, out_stride, p0, p1); break;
            case 2: copy_columns(src, s, 2, o, out_stride, p0, p1); break;
            case 3: copy_columns(src, s, 3, o, out_stride, p0, p1); break;
            case 4: copy_columns(src, s, 4, o, out_stride, p0, p1); break;
            default: copy_columns(src, s, c, o, out_stride, p0, p1);
            }
            o += c;
        }
    }
}

/* One float32 map's `channels` into its columns of pixels [p0, p1), as 32-bit words: the
 * same bits, NaN payloads included. */
static inline void copy_words(const uint32_t *src, int64_t stride, int64_t channels,
                              uint32_t *out, int64_t out_stride, int64_t p0, int64_t p1) {
    for (int64_t p = p0; p < p1; ++p)
        for (int64_t k = 0; k < channels; ++k) out[p * out_stride + k] = src[p * stride + k];
}

/* out (float32, out_stride) = [map_0 | map_1 | ...] (float32): torch.cat(maps, dim=1) of
 * channels-last maps, which PyTorch copies pixel by pixel and map by map. */
void flowgru_cat_f32(int32_t threads, int64_t pixels, int32_t count, const uint32_t *const *maps,
                     const int64_t *channels, const int64_t *strides, uint32_t *out,
                     int64_t out_stride) {
    int64_t blocks = (pixels + CAT_BLOCK - 1) / CAT_BLOCK;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t b = 0; b < blocks; ++b) {
        int64_t p0 = b * CAT_BLOCK, p1 = p0 + CAT_BLOCK < pixels ? p0 + CAT_BLOCK : pixels;
        uint32_t *o = out;
        for (int32_t m = 0; m < count; ++m) {
            const uint32_t *src = maps[m];
            int64_t c = channels[m], s = strides[m];
            switch (c) { /* the channel counts of small maps as constants: unrolled loops */
            case 1: copy_words(src, s, 1, o, out_stride, p0, p1); break;
            case 2: copy_words(src, s, 2, o, out_stride, p0, p1); break;
            case 3: copy_words(src, s, 3, o, out_stride, p0, p1); break;
            case 4: copy_words(src, s, 4, o, out_stride, p0, p1); break;
            default: copy_words(src, s, c, o, out_stride, p0, p1);
            }
            o += c;
        }
    }
}

/* out (bf16, out_stride) = [bf16(scale_0 * map_0) | bf16(scale_1 * map_1) | ...] of bf16 maps:
 * torch.cat([s * m for s, m in zip(scales, maps)], dim=1), each scale as the float32 value of
 * its bf16 rounding (what a 0-dim float32 tensor times a bf16 map multiplies by). */
void flowgru_scaled_cat_bf16(int32_t threads, int64_t pixels, int32_t count,
                             const bf16 *const *maps, const int64_t *channels,
                             const int64_t *strides, const float *scales, bf16 *out,
                             int64_t out_stride) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t p = 0; p < pixels; ++p) {
        bf16 *o = out + p * out_stride;
        for (int32_t m = 0; m < count; ++m) {
            const bf16 *src = maps[m] + p * strides[m];
            const float scale = scales[m];
            for (int64_t k = 0; k < channels[m]; ++k) o[k] = to_bf16(scale * from_bf16(src[k]));
            o += channels[m];
        }
    }
}

/* out (bf16) = bf16(float(a) * b): r ⊙ h̄ cast for the conv of eq. 4
 * (reset.float().mul_(aligned).to(torch.bfloat16)). */
void flowgru_mul_to_bf16(int32_t threads, int64_t pixels, int64_t channels, const bf16 *a, int64_t a_stride,
                         const float *b, int64_t b_stride, bf16 *out, int64_t out_stride) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t p = 0; p < pixels; ++p) {
        const bf16 *x = a + p * a_stride;
        const float *y = b + p * b_stride;
        bf16 *o = out + p * out_stride;
        for (int64_t k = 0; k < channels; ++k) o[k] = to_bf16(from_bf16(x[k]) * y[k]);
    }
}

/* out (float32) = float(bf16(float(a) + float(b))): the bf16 sum, widened
 * ((a + b).float() for bf16 a, b). */
void flowgru_add_to_float(int32_t threads, int64_t pixels, int64_t channels, const bf16 *a, int64_t a_stride,
                          const bf16 *b, int64_t b_stride, float *out, int64_t out_stride) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t p = 0; p < pixels; ++p) {
        const bf16 *x = a + p * a_stride;
        const bf16 *y = b + p * b_stride;
        float *o = out + p * out_stride;
        for (int64_t k = 0; k < channels; ++k)
            o[k] = from_bf16(to_bf16(from_bf16(x[k]) + from_bf16(y[k])));
    }
}

/* eq. 5 with the bf16 gate z and candidate: c = bf16(t) of the float32 tanh t,
 * out = float(bf16(1 - z)) * h̄ + float(bf16(z * c)), in float32. */
void flowgru_gru_update(int32_t threads, int64_t pixels, int64_t channels, const bf16 *z, int64_t z_stride,
                        const float *t, int64_t t_stride, const float *h, int64_t h_stride,
                        float *out, int64_t out_stride) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t p = 0; p < pixels; ++p) {
        const bf16 *zp = z + p * z_stride;
        const float *tp = t + p * t_stride;
        const float *hp = h + p * h_stride;
        float *o = out + p * out_stride;
        for (int64_t k = 0; k < channels; ++k) {
            float u = from_bf16(zp[k]);
            float c = from_bf16(to_bf16(tp[k]));
            float kept = from_bf16(to_bf16(1.0f - u)) * hp[k];
            o[k] = kept + from_bf16(to_bf16(u * c));
        }
    }
}
