/* Fused CPU kernel for lerobot_normals.normals.depth_to_normals.
 *
 * Why a kernel: the torch version makes ~30 passes over the image and is bound by memory traffic
 * and per-op overhead; this does the same arithmetic in two passes (inverse depth into an L2-sized
 * scratch image, then derivatives, normal, grazing test and normalisation per pixel). The maths,
 * the tie-breaking and the invalid-pixel rules are the torch version's; geometry.py documents them.
 *
 * Plain C99 with no Python or torch headers, so it compiles in well under a second; geometry.py
 * builds it on first use and calls it through ctypes (which releases the GIL, so batch chunks run
 * on several threads). Border rows/columns use the only one-sided difference they have.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* The smaller of the backward and forward difference (ties go forward, like the torch version). */
#define PICK(db, df, d, j)                            \
    do {                                              \
        float ab_ = fabsf(db), af_ = fabsf(df);       \
        d = (ab_ < af_) ? (db) : (df);                \
        j = (ab_ < af_) ? ab_ : af_;                  \
    } while (0)

/* Normal from the derivatives, grazing test, normalisation. The grazing test is
 * max(ju * ax, jv * ay) <= w0 * t with (ax, ay, t) = (1, 1, tan/fx) for square pixels (the torch
 * version's form) and (fx, fy, tan) otherwise; branch-free so the row loop vectorises. */
static inline void finish(float w0, float du, float ju, float dv, float jv, float u, float v, float fx,
                          float fy, float ax, float ay, float t, uint8_t depth_ok, float *nx, float *ny, float *nz,
                          uint8_t *ok_out) {
    const float x = -fx * du, y = -fy * dv, z = du * u + dv * v - w0;
    const uint8_t ok = depth_ok & (fmaxf(ju * ax, jv * ay) <= w0 * t);
    const float r = 1.0f / sqrtf(x * x + y * y + z * z);
    const float s = ok ? r : 0.0f;
    *nx = x * s;
    *ny = y * s;
    *nz = z * s;
    *ok_out = ok;
}

/* Vertical difference at column x: mode 0 = top row (forward only), 1 = interior, 2 = bottom row. */
static inline void vertical(const float *up, const float *down, float w0, int64_t x, int mode, float *dv, float *jv) {
    if (mode == 0) {
        *dv = down[x] - w0;
        *jv = fabsf(*dv);
    } else if (mode == 2) {
        *dv = w0 - up[x];
        *jv = fabsf(*dv);
    } else {
        float d, j;
        PICK(w0 - up[x], down[x] - w0, d, j);
        *dv = d;
        *jv = j;
    }
}

/* One row of output; up/down are the neighbouring rows of inverse depth (unused at the border).
 * Always inlined with a constant mode, so the interior loop is branch-free and vectorises. */
static inline __attribute__((always_inline)) void row(const float *restrict w, const float *restrict up,
                                                      const float *restrict down, int mode, uint8_t *restrict ok,
                                                      int64_t W, float v, float fx, float fy, float cx, float ax,
                                                      float ay, float t, float *restrict nx,
                                                      float *restrict ny, float *restrict nz) {
    float du, ju, dv, jv;
    du = w[1] - w[0];
    vertical(up, down, w[0], 0, mode, &dv, &jv);
    finish(w[0], du, fabsf(du), dv, jv, -cx, v, fx, fy, ax, ay, t, ok[0], nx, ny, nz, ok);
    for (int64_t x = 1; x < W - 1; ++x) {
        const float w0 = w[x];
        PICK(w0 - w[x - 1], w[x + 1] - w0, du, ju);
        vertical(up, down, w0, x, mode, &dv, &jv);
        finish(w0, du, ju, dv, jv, (float)x - cx, v, fx, fy, ax, ay, t, ok[x], nx + x, ny + x,
               nz + x, ok + x);
    }
    const int64_t e = W - 1;
    du = w[e] - w[e - 1];
    vertical(up, down, w[e], e, mode, &dv, &jv);
    finish(w[e], du, fabsf(du), dv, jv, (float)e - cx, v, fx, fy, ax, ay, t, ok[e], nx + e,
           ny + e, nz + e, ok + e);
}

/* Items [b0, b1) of a (B, 1, H, W) z-depth batch -> normals (B, 3, H, W) and valid (B, 1, H, W).
 * K holds 9 floats per item (k_stride = 9) or one shared matrix (k_stride = 0).
 * Returns 0, or -1 when the scratch image cannot be allocated. */
int lrn_depth_to_normals(const float *depth, const float *K, int64_t k_stride, int64_t b0, int64_t b1, int64_t H,
                         int64_t W, float min_depth, float max_depth, float tan_max, float *normals,
                         uint8_t *valid) {
    const int64_t hw = H * W;
    float *w = (float *)malloc((size_t)hw * sizeof(float));
    if (w == NULL) return -1;
    for (int64_t b = b0; b < b1; ++b) {
        const float *z = depth + b * hw;
        const float *k = K + b * k_stride;
        const float fx = k[0], cx = k[2], fy = k[4], cy = k[5];
        const int square = fx == fy;
        const float ax = square ? 1.0f : fx, ay = square ? 1.0f : fy, t = square ? tan_max / fx : tan_max;
        uint8_t *ok = valid + b * hw;
        for (int64_t i = 0; i < hw; ++i) {
            const float zi = z[i];
            const uint8_t good = (zi > min_depth) & (zi < max_depth); /* false for NaN */
            ok[i] = good;
            w[i] = good ? 1.0f / zi : 0.0f; /* invalid = "at infinity": a step to it is a full jump */
        }
        float *nx = normals + b * 3 * hw, *ny = nx + hw, *nz = ny + hw;
        for (int64_t y = 0; y < H; ++y) {
            const float *wr = w + y * W;
            const int64_t o = y * W;
            const float v = (float)y - cy;
            if (y == 0)
                row(wr, wr, wr + W, 0, ok + o, W, v, fx, fy, cx, ax, ay, t, nx + o, ny + o, nz + o);
            else if (y == H - 1)
                row(wr, wr - W, wr, 2, ok + o, W, v, fx, fy, cx, ax, ay, t, nx + o, ny + o, nz + o);
            else
                row(wr, wr - W, wr + W, 1, ok + o, W, v, fx, fy, cx, ax, ay, t, nx + o, ny + o,
                    nz + o);
        }
    }
    free(w);
    return 0;
}

/* ---- Any camera model: a per-pixel ray map instead of a pinhole's affine rays ----------------------
 *
 * The surface point of pixel i is P_i = r_i / w_i (r_i its ray, w_i = 1 / depth along it). Along each
 * image axis the tangent through the neighbour on the chosen side (the smaller |dw|, ties forward,
 * as above) is T = w0 * dr - dw * r0, a positive multiple of P_neighbour - P_0 with the sign of the
 * axis, hence exact on planes for any lens. The normal is T_v x T_u (camera-facing by construction:
 * its dot with r0 is -w0^2 (dr_u x dr_v) . r0 < 0 for an orientation-preserving lens). A pixel is
 * invalid when its depth or ray is, when its normal vanishes, or when a tangent is tilted towards the
 * ray by more than the grazing angle: (T . r0)^2 > sin^2(angle) |T|^2 |r0|^2. */
static inline void tangent(const float *restrict w, const float *restrict rx, const float *restrict ry,
                           const float *restrict rz, int64_t i, int64_t step, int mode, float *t) {
    const float w0 = w[i];
    int fwd;
    if (mode == 0)
        fwd = 1;
    else if (mode == 2)
        fwd = 0;
    else
        fwd = !(fabsf(w0 - w[i - step]) < fabsf(w[i + step] - w0));
    const int64_t a = fwd ? i : i - step, b = fwd ? i + step : i;
    const float dw = w[b] - w[a];
    t[0] = w0 * (rx[b] - rx[a]) - dw * rx[i];
    t[1] = w0 * (ry[b] - ry[a]) - dw * ry[i];
    t[2] = w0 * (rz[b] - rz[a]) - dw * rz[i];
}

/* Items [b0, b1) of a (B, 1, H, W) batch of depth along the rays (z-depth for rays with z = 1, range
 * for unit rays) -> normals (B, 3, H, W), valid (B, 1, H, W). rays is (3, H, W) per item
 * (ray_stride = 3 H W) or shared (ray_stride = 0). Returns 0, or -1 when scratch cannot be allocated. */
int lrn_depth_to_normals_rays(const float *depth, const float *rays, int64_t ray_stride, int64_t b0, int64_t b1,
                              int64_t H, int64_t W, float min_depth, float max_depth, float sin2_max,
                              float *normals, uint8_t *valid) {
    const int64_t hw = H * W;
    float *w = (float *)malloc((size_t)hw * sizeof(float));
    if (w == NULL) return -1;
    for (int64_t b = b0; b < b1; ++b) {
        const float *z = depth + b * hw;
        const float *rx = rays + b * ray_stride, *ry = rx + hw, *rz = ry + hw;
        uint8_t *ok = valid + b * hw;
        for (int64_t i = 0; i < hw; ++i) {
            const float zi = z[i];
            const uint8_t good = (zi > min_depth) & (zi < max_depth) & ((rx[i] != 0.0f) | (ry[i] != 0.0f) | (rz[i] != 0.0f));
            ok[i] = good;
            w[i] = good ? 1.0f / zi : 0.0f;
        }
        float *nx = normals + b * 3 * hw, *ny = nx + hw, *nz = ny + hw;
        for (int64_t y = 0; y < H; ++y) {
            const int vmode = y == 0 ? 0 : (y == H - 1 ? 2 : 1);
            for (int64_t x = 0; x < W; ++x) {
                const int64_t i = y * W + x;
                const int umode = x == 0 ? 0 : (x == W - 1 ? 2 : 1);
                float tu[3], tv[3];
                tangent(w, rx, ry, rz, i, 1, umode, tu);
                tangent(w, rx, ry, rz, i, W, vmode, tv);
                const float n0 = tv[1] * tu[2] - tv[2] * tu[1];
                const float n1 = tv[2] * tu[0] - tv[0] * tu[2];
                const float n2 = tv[0] * tu[1] - tv[1] * tu[0];
                const float rr = rx[i] * rx[i] + ry[i] * ry[i] + rz[i] * rz[i];
                const float du = tu[0] * rx[i] + tu[1] * ry[i] + tu[2] * rz[i];
                const float dv = tv[0] * rx[i] + tv[1] * ry[i] + tv[2] * rz[i];
                const float uu = tu[0] * tu[0] + tu[1] * tu[1] + tu[2] * tu[2];
                const float vv = tv[0] * tv[0] + tv[1] * tv[1] + tv[2] * tv[2];
                const float nn = n0 * n0 + n1 * n1 + n2 * n2;
                const uint8_t good = ok[i] & (du * du <= sin2_max * uu * rr) & (dv * dv <= sin2_max * vv * rr) & (nn > 0.0f);
                const float s = good ? 1.0f / sqrtf(nn) : 0.0f;
                nx[i] = n0 * s;
                ny[i] = n1 * s;
                nz[i] = n2 * s;
                ok[i] = good;
            }
        }
    }
    free(w);
    return 0;
}
