/* Fused CPU kernels for the recurrent setup's update (sb3_ccfpg/kernels.py compiles and loads them).

   PyTorch runs a GRU step as about ten element-wise operations forward and twenty backward, and
   the attention's sender softmax as several passes over (B, N, N, D') tensors; on CPU with these
   small tensors each operation costs more to dispatch and to stream through memory than to
   compute. Each function here is one pass over its rows. The matrix products stay in PyTorch.

   All arrays are float32, C-contiguous. expf and tanhf are declared with their SIMD variants
   (glibc's libmvec), so the loops vectorise without -ffast-math: IEEE semantics (NaN, inf) hold.
*/
#include <stddef.h>

/* Rows are split over `threads` OpenMP threads (the caller passes torch.get_num_threads(); the
   runtime is the libgomp PyTorch loaded) from this many elements on; below it one is faster. */
#define PARALLEL_MIN 4096

extern float expf(float) __attribute__((__simd__("notinbranch")));
extern float tanhf(float) __attribute__((__simd__("notinbranch")));

static inline float sigmoid(float x) { return 1.0f / (1.0f + expf(-x)); }

/* One GRU step for B rows of width H, PyTorch's gate order (r, z, n):
     r = sigmoid(gx_r + gh_r + b_hr), z = sigmoid(gx_z + gh_z + b_hz),
     n = tanh(gx_n + r * hn) with hn = gh_n + b_hn,   h' = (1 - z) * n + z * h
   gx = W_ih x + b_ih (B, 3H); gh = W_hh h (B, 3H), without its bias b_hh (3H), added here; h, h_next
   (B, H). saved (B, 4H) gets r, z, n and hn for the backward pass. */
void gru_step_forward(const float *gx, const float *gh, const float *b_hh, const float *h, float *h_next,
                      float *saved, long B, long H, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads) if (B * H >= PARALLEL_MIN)
    for (long b = 0; b < B; ++b) {
        const float *gxb = gx + b * 3 * H, *ghb = gh + b * 3 * H, *hb = h + b * H;
        float *out = h_next + b * H, *sb = saved + b * 4 * H;
#pragma omp simd
        for (long k = 0; k < H; ++k) {
            float r = sigmoid(gxb[k] + ghb[k] + b_hh[k]);
            float z = sigmoid(gxb[H + k] + ghb[H + k] + b_hh[H + k]);
            float hn = ghb[2 * H + k] + b_hh[2 * H + k];
            float n = tanhf(gxb[2 * H + k] + r * hn);
            sb[k] = r;
            sb[H + k] = z;
            sb[2 * H + k] = n;
            sb[3 * H + k] = hn;
            out[k] = n + z * (hb[k] - n);
        }
    }
}

/* The same step backward. dh (B, H): dL/dh' from later steps, to which this step's own output
   gradient g_out (B, H; NULL: none) is added. Writes the gradients of the gate pre-activations, dgx
   with respect to gx and dgh with respect to W_hh h (B, 3H; they differ only in n, where hn is
   scaled by r), adds their sums over rows to db_ih and db_hh (3H), and writes dh_direct = dh * z,
   the part of dL/dh that bypasses W_hh (the caller adds dgh W_hh). The bias sums go over `blocks`
   fixed blocks of rows (scratch: blocks * 4H floats), then block by block in order: the same bits
   with any number of threads. */
void gru_step_backward(const float *dh, const float *g_out, const float *saved, const float *h, float *dgx,
                       float *dgh, float *dh_direct, float *db_ih, float *db_hh, float *scratch, long blocks,
                       long B, long H, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads) if (B * H >= PARALLEL_MIN)
    for (long block = 0; block < blocks; ++block) {
        float *sum = scratch + block * 4 * H; /* this block's sums of dr, dz, dn and dn * r */
        for (long k = 0; k < 4 * H; ++k) sum[k] = 0.0f;
        for (long b = B * block / blocks; b < B * (block + 1) / blocks; ++b) {
            const float *db = dh + b * H, *gob = g_out ? g_out + b * H : 0, *sb = saved + b * 4 * H, *hb = h + b * H;
            float *dgxb = dgx + b * 3 * H, *dghb = dgh + b * 3 * H, *ddb = dh_direct + b * H;
#pragma omp simd
            for (long k = 0; k < H; ++k) {
                float r = sb[k], z = sb[H + k], n = sb[2 * H + k], hn = sb[3 * H + k];
                float g = gob ? db[k] + gob[k] : db[k];
                float dn = g * (1.0f - z) * (1.0f - n * n); /* through tanh */
                float dz = g * (hb[k] - n) * z * (1.0f - z);  /* through sigmoid */
                float dr = dn * hn * r * (1.0f - r);           /* through sigmoid */
                dgxb[k] = dr;
                dghb[k] = dr;
                dgxb[H + k] = dz;
                dghb[H + k] = dz;
                dgxb[2 * H + k] = dn;
                dghb[2 * H + k] = dn * r;
                ddb[k] = g * z;
                sum[k] += dr;
                sum[H + k] += dz;
                sum[2 * H + k] += dn;
                sum[3 * H + k] += dn * r;
            }
        }
    }
    for (long block = 0; block < blocks; ++block) {
        const float *sum = scratch + block * 4 * H;
        for (long k = 0; k < 3 * H; ++k) {
            db_ih[k] += sum[k];
            db_hh[k] += sum[k < 2 * H ? k : k + H]; /* r and z: the same gradient; n: scaled by r */
        }
    }
}

/* CCFPG's sender attention, element-wise in D' (sb3_ccfpg/aggregator.py has the formula):
     alpha_ij = softmax over senders j != i of q_i * k_j,   u_i = sum_{j != i} alpha_ij * v_j
   q, k, v, u: (B, N, D); alpha: (B, N receivers, N senders, D), zero on the self pairs. N >= 2. */
void attention_forward(const float *q, const float *k, const float *v, float *u, float *alpha, long B,
                       long N, long D, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads) if (B * N * D >= PARALLEL_MIN)
    for (long b = 0; b < B; ++b) {
        float peak[D], total[D], acc[D];
        const float *qb = q + b * N * D, *kb = k + b * N * D, *vb = v + b * N * D;
        for (long i = 0; i < N; ++i) {
            const float *qi = qb + i * D;
            float *ai = alpha + (b * N + i) * N * D, *ui = u + (b * N + i) * D;
            const float *first = kb + (i == 0 ? 1 : 0) * D;
            for (long d = 0; d < D; ++d) {
                peak[d] = qi[d] * first[d];
                total[d] = 0.0f;
                acc[d] = 0.0f;
            }
            for (long j = 0; j < N; ++j) {
                const float *kj = kb + j * D;
                if (j == i) continue;
#pragma omp simd
                for (long d = 0; d < D; ++d) {
                    float s = qi[d] * kj[d];
                    peak[d] = s > peak[d] ? s : peak[d];
                }
            }
            for (long j = 0; j < N; ++j) {
                const float *kj = kb + j * D, *vj = vb + j * D;
                float *aij = ai + j * D;
                if (j == i) {
                    for (long d = 0; d < D; ++d) aij[d] = 0.0f;
                    continue;
                }
#pragma omp simd
                for (long d = 0; d < D; ++d) {
                    float e = expf(qi[d] * kj[d] - peak[d]);
                    aij[d] = e;
                    total[d] += e;
                    acc[d] += e * vj[d];
                }
            }
            for (long d = 0; d < D; ++d) {
                total[d] = 1.0f / total[d];
                ui[d] = acc[d] * total[d];
            }
            for (long j = 0; j < N; ++j) {
                float *aij = ai + j * D;
#pragma omp simd
                for (long d = 0; d < D; ++d) aij[d] *= total[d];
            }
        }
    }
}

/* Its backward, with g = dL/du (B, N, D) and dL/ds_ij = alpha_ij * g_i * (v_j - u_i):
     gv_j = sum_i alpha_ij g_i,  gq_i = sum_j dL/ds_ij k_j,  gk_j = sum_i dL/ds_ij q_i   */
void attention_backward(const float *q, const float *k, const float *v, const float *u, const float *alpha,
                        const float *g, float *gq, float *gk, float *gv, long B, long N, long D, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads) if (B * N * D >= PARALLEL_MIN)
    for (long b = 0; b < B; ++b) {
        const long row = b * N * D;
        for (long x = row; x < row + N * D; ++x) {
            gq[x] = 0.0f;
            gk[x] = 0.0f;
            gv[x] = 0.0f;
        }
        for (long i = 0; i < N; ++i) {
            const float *qi = q + row + i * D, *ui = u + row + i * D, *gi = g + row + i * D;
            const float *ai = alpha + (b * N + i) * N * D;
            float *gqi = gq + row + i * D;
            for (long j = 0; j < N; ++j) {
                if (j == i) continue;
                const float *aij = ai + j * D, *kj = k + row + j * D, *vj = v + row + j * D;
                float *gkj = gk + row + j * D, *gvj = gv + row + j * D;
#pragma omp simd
                for (long d = 0; d < D; ++d) {
                    float w = aij[d] * gi[d];
                    float ds = w * (vj[d] - ui[d]);
                    gvj[d] += w;
                    gqi[d] += ds * kj[d];
                    gkj[d] += ds * qi[d];
                }
            }
        }
    }
}

extern float logf(float) __attribute__((__simd__("notinbranch")));

/* The attention's entropy over senders, entropy_id = -sum_j alpha_ijd log alpha_ijd, for alpha
   (B, N, N, D) into entropy (B, N, D); the self pairs' alpha = 0 contribute 0. */
void sender_entropy(const float *alpha, float *entropy, long B, long N, long D, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads) if (B * N * D >= PARALLEL_MIN)
    for (long row = 0; row < B * N; ++row) {
        float *e = entropy + row * D;
        for (long d = 0; d < D; ++d) e[d] = 0.0f;
        for (long j = 0; j < N; ++j) {
            const float *a = alpha + (row * N + j) * D;
#pragma omp simd
            for (long d = 0; d < D; ++d) e[d] -= a[d] == 0.0f ? 0.0f : a[d] * logf(a[d]); /* NaN stays NaN */
        }
    }
}
