/* The compiled CPU neighbor loop over a Morton-sorted cell table (see cpu_loop.py).
 *
 * Built at first use by rdpe_torch/spatial/cpu_loop.py with the system C compiler and loaded
 * through ctypes; no Python or torch headers. Every pointer comes from a contiguous CPU tensor.
 *
 * One call visits centers (sorted positions) in the order given, and for each center the runs of
 * the cells at the grid's offsets (rdpe's order: last axis outermost, x innermost), ascending
 * sorted position within a run: the candidate order of neighbors.py's compact method. A pair is
 * kept when its squared distance, computed in the dtype of the positions (d = x_j - x_i per axis,
 * the minimum image d - L floor(d / L + 1/2) on periodic axes, then d0^2 + d1^2 [+ d2^2] summed
 * in that order, fused multiply-adds after the first square where torch's addcmul uses them),
 * is below r^2 rounded to that dtype.
 *
 * Output goes into caller-owned buffers of a fixed capacity; a center's row is written whole or
 * not at all, and `next` says where to resume, so the caller grows its buffers and calls again.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

#define MAX_OFFSETS 27

typedef struct {
    int64_t dim;            /* D, 2 or 3 */
    int64_t num;            /* A: particles of the table that belong to a cell (sorted positions 0..A-1) */
    const int64_t *cells;   /* [A, D] cell coordinates of the sorted particles */
    const int64_t *world;   /* [A] world of the sorted particles */
    const int64_t *shape;   /* [D] cells per axis */
    const int64_t *periodic;/* [D] 1 where the axis wraps */
    const double *lengths;  /* [D] period of each axis (used on periodic axes only) */
    const int64_t *offsets; /* [O, D] cell offsets in rdpe's order */
    int64_t num_offsets;    /* O */
    int64_t self_slot;      /* index of the zero offset */
    const int64_t *tstart;  /* dense table: [B * C] run start per cell, or NULL (sparse: binary search) */
    const int64_t *tend;
    int64_t num_cells;      /* C, cells per world */
    const int64_t *keys;    /* [A] sorted keys (sparse lookups) */
    int64_t key_shift;      /* world << key_shift | morton(cell) */
    int64_t half;           /* 1: offsets from self_slot on, the own cell from the center + 1 on */
    const int64_t *visit;   /* [V] sorted positions of the centers in visit order, or NULL: 0..V-1 */
    int64_t num_visit;      /* V */
    const int64_t *order;   /* [A] original index of each sorted position (needed by the flags below) */
    int64_t original;       /* 1: write original indices (order[.]) instead of sorted positions */
    int64_t upper_only;     /* 1: keep only neighbors of larger original index than the center */
    int64_t self_loops;     /* 1: the center is its own neighbor (dist2 0), in candidate order */
    int64_t orient;         /* 1 (half lists, original indices): write (min, max) of each pair */
    int64_t fused;          /* 1: accumulate d^2 with fused multiply-adds (as torch's addcmul does on AVX2) */
    int64_t cull;           /* 1: skip a cell whose box lies farther than the radius from the center */
    const double *origin;   /* [D] lower corner of cell 0 (for cull) */
    const double *cell_size;/* [D] cell edge lengths (for cull) */
} Query;

typedef struct {
    int64_t capacity;       /* pairs the buffers hold */
    int64_t *center;        /* [capacity] or NULL */
    int64_t *other;         /* [capacity] (required) */
    void *dist2;            /* [capacity] in the dtype of the positions, or NULL */
    int64_t *rank;          /* [capacity] candidate rank among the center's non-self candidates, or NULL */
    int64_t next;           /* in: visit index to start at; out: first visit index not written */
    int64_t written;        /* out: pairs written */
    int64_t occupancy;      /* out (max with its input): particles in the fullest own cell seen */
    int64_t most;           /* out (max with its input): the longest row written */
    int64_t *row_count;     /* [V] neighbors of each visited center, or NULL */
} Output;

static int64_t spread3(int64_t v) {
    v &= 0x1FFFFF;
    v = (v | (v << 32)) & 0x1F00000000FFFFLL;
    v = (v | (v << 16)) & 0x1F0000FF0000FFLL;
    v = (v | (v << 8)) & 0x100F00F00F00F00FLL;
    v = (v | (v << 4)) & 0x10C30C30C30C30C3LL;
    v = (v | (v << 2)) & 0x1249249249249249LL;
    return v;
}

static int64_t spread2(int64_t v) {
    v &= 0x7FFFFFFF;
    v = (v | (v << 16)) & 0x0000FFFF0000FFFFLL;
    v = (v | (v << 8)) & 0x00FF00FF00FF00FFLL;
    v = (v | (v << 4)) & 0x0F0F0F0F0F0F0F0FLL;
    v = (v | (v << 2)) & 0x3333333333333333LL;
    v = (v | (v << 1)) & 0x5555555555555555LL;
    return v;
}

static int64_t lower_bound(const int64_t *keys, int64_t n, int64_t key) {
    int64_t lo = 0, hi = n;
    while (lo < hi) {
        int64_t mid = lo + ((hi - lo) >> 1);
        if (keys[mid] < key) lo = mid + 1; else hi = mid;
    }
    return lo;
}

/* The runs [start, end) of the cells around sorted position c, one per offset (empty outside
 * open axes), and each cell's box [lo, hi) per axis in unwrapped coordinates around c's cell
 * (infinite where the box is unbounded: the clamped edge cells of open axes, and periodic axes
 * of one or two cells, whose one cell lies on both sides). Returns the number of runs. */
static int64_t cell_runs(const Query *q, int64_t c, int64_t *start, int64_t *end, double *lo, double *hi) {
    const int64_t dim = q->dim;
    const int64_t *cell = q->cells + c * dim;
    const int64_t w = q->world[c];
    const int64_t first = q->half ? q->self_slot : 0;
    int64_t count = 0;
    for (int64_t o = first; o < q->num_offsets; ++o) {
        const int64_t *off = q->offsets + o * dim;
        int64_t nb[3];
        int inside = 1;
        for (int64_t a = 0; a < dim; ++a) {
            int64_t v = cell[a] + off[a];
            const int64_t n = q->shape[a];
            if (q->cull) {
                const double size = q->cell_size[a], base = q->origin[a] + (double)v * size;
                const int unbounded = q->periodic[a] && n <= 2;
                lo[count * 3 + a] = unbounded || (!q->periodic[a] && v <= 0) ? -INFINITY : base;
                hi[count * 3 + a] = unbounded || (!q->periodic[a] && v >= n - 1) ? INFINITY : base + size;
            }
            if (q->periodic[a]) {
                v %= n;
                if (v < 0) v += n;
            } else if (v < 0 || v >= n) {
                inside = 0;
            }
            nb[a] = v;
        }
        int64_t s = 0, e = 0;
        if (inside) {
            if (q->tstart) {
                int64_t lin = 0;
                for (int64_t a = dim - 1; a >= 0; --a) lin = lin * q->shape[a] + nb[a];
                const int64_t slot = w * q->num_cells + lin;
                s = q->tstart[slot];
                e = q->tend[slot];
            } else {
                int64_t code = dim == 3 ? (spread3(nb[0]) | (spread3(nb[1]) << 1) | (spread3(nb[2]) << 2))
                                        : (spread2(nb[0]) | (spread2(nb[1]) << 1));
                const int64_t key = (w << q->key_shift) | code;
                s = lower_bound(q->keys, q->num, key);
                e = lower_bound(q->keys, q->num, key + 1);
                if (e < s) e = s;
            }
        }
        start[count] = s;
        end[count] = e;
        ++count;
    }
    return count;
}

/* Rows written by the traversal, one per visited center; `emit` holds the flags. */
#define DEFINE_PAIRS(NAME, T, FMA)                                                                      \
int64_t NAME(const Query *q, const T *restrict pos, double radius2, Output *out) {                      \
    const int64_t dim = q->dim;                                                                      \
    const T r2 = (T)radius2;                                                                         \
    T len0 = 1, len1 = 1, len2 = 1;                                                                  \
    const int w0 = (int)q->periodic[0], w1 = (int)q->periodic[1], w2 = dim == 3 ? (int)q->periodic[2] : 0; \
    len0 = (T)q->lengths[0]; len1 = (T)q->lengths[1]; if (dim == 3) len2 = (T)q->lengths[2];         \
    const int fused = (int)q->fused, half = (int)q->half, self_loops = (int)q->self_loops;            \
    const int upper_only = (int)q->upper_only, orient = (int)q->orient, original = (int)q->original;  \
    const int64_t *restrict visit = q->visit, *restrict order = q->order;                            \
    const int64_t *restrict cells = q->cells, *restrict world = q->world;                            \
    const int64_t num_visit = q->num_visit, capacity = out->capacity;                                \
    int64_t *restrict o_center = out->center, *restrict o_other = out->other;                        \
    int64_t *restrict o_rank = out->rank, *restrict o_count = out->row_count;                        \
    T *restrict o_d2 = (T *)out->dist2;                                                              \
    int64_t start[MAX_OFFSETS], end[MAX_OFFSETS];                                                    \
    double lo[MAX_OFFSETS * 3], hi[MAX_OFFSETS * 3];                                                 \
    const int cull = (int)q->cull;                                                                   \
    const double cull2 = radius2 * (1.0 + 1e-4); /* slack far above the dtype's rounding */          \
    int64_t runs = 0, cached = -1;                                                                   \
    int64_t written = 0;                                                                             \
    int64_t v = out->next;                                                                           \
    int64_t occupancy = out->occupancy, most = out->most;                                            \
    const int64_t self_index = half ? 0 : q->self_slot;                                              \
    for (; v < num_visit; ++v) {                                                                     \
        const int64_t c = visit ? visit[v] : v;                                                      \
        /* consecutive centers of one cell share their runs */                                       \
        if (cached < 0 || world[cached] != world[c] || cells[cached * dim] != cells[c * dim]         \
            || cells[cached * dim + 1] != cells[c * dim + 1]                                         \
            || (dim == 3 && cells[cached * dim + 2] != cells[c * dim + 2])) {                        \
            runs = cell_runs(q, c, start, end, lo, hi);                                              \
            cached = c;                                                                              \
            const int64_t own = end[self_index] - start[self_index];                                 \
            if (own > occupancy) occupancy = own;                                                    \
        }                                                                                            \
        const T xi0 = pos[c * dim], xi1 = pos[c * dim + 1], xi2 = dim == 3 ? pos[c * dim + 2] : 0;    \
        const int64_t ci = order ? order[c] : c;                                                     \
        double xc[3] = {(double)xi0, (double)xi1, (double)xi2};                                      \
        if (cull) { /* the center in its own cell's period (positions need not be wrapped) */        \
            for (int64_t a = 0; a < dim; ++a) if (q->periodic[a]) {                                  \
                const double L = q->lengths[a];                                                      \
                xc[a] -= L * floor((xc[a] - q->origin[a]) / L);                                      \
            }                                                                                        \
        }                                                                                            \
        const int64_t row_begin = written;                                                           \
        int64_t rank = 0;                                                                            \
        int full = 0;                                                                                \
        for (int64_t k = 0; k < runs && !full; ++k) {                                                \
            const int64_t s = (half && k == 0) ? c + 1 : start[k];                                   \
            const int64_t e = end[k];                                                                \
            if (cull && e > s) {                                                                     \
                double gap2 = 0;                                                                     \
                for (int64_t a = 0; a < dim; ++a) {                                                  \
                    const double below = lo[k * 3 + a] - xc[a], above = xc[a] - hi[k * 3 + a];        \
                    const double g = below > 0 ? below : above > 0 ? above : 0;                      \
                    gap2 += g * g;                                                                   \
                }                                                                                    \
                if (gap2 > cull2) continue;                                                          \
            }                                                                                        \
            for (int64_t o = s; o < e; ++o) {                                                        \
                const int is_self = o == c;                                                          \
                if (is_self && !self_loops) continue;                                                \
                rank += !is_self;                                                                    \
                if (upper_only && !is_self && order[o] <= ci) continue;                              \
                const T *restrict xj = pos + o * dim;                                                \
                T d = xj[0] - xi0;                                                                   \
                if (w0) d = d - len0 * (T)floor((double)(d / len0 + (T)0.5));                        \
                T dist2 = d * d;                                                                     \
                d = xj[1] - xi1;                                                                     \
                if (w1) d = d - len1 * (T)floor((double)(d / len1 + (T)0.5));                        \
                dist2 = fused ? FMA(d, d, dist2) : dist2 + d * d;                                    \
                if (dim == 3) {                                                                      \
                    d = xj[2] - xi2;                                                                 \
                    if (w2) d = d - len2 * (T)floor((double)(d / len2 + (T)0.5));                    \
                    dist2 = fused ? FMA(d, d, dist2) : dist2 + d * d;                                \
                }                                                                                    \
                if (is_self) dist2 = 0;                                                              \
                if (!(dist2 < r2)) continue;                                                         \
                if (written >= capacity) { full = 1; break; }                                        \
                int64_t first = c, second = o;                                                       \
                if (original) { first = ci; second = order[o]; }                                     \
                if (orient && second < first) { const int64_t t = first; first = second; second = t; } \
                if (o_center) o_center[written] = first;                                             \
                o_other[written] = second;                                                           \
                if (o_d2) o_d2[written] = dist2;                                                     \
                if (o_rank) o_rank[written] = is_self ? -1 : rank - 1;                               \
                ++written;                                                                           \
            }                                                                                        \
        }                                                                                            \
        if (full) { written = row_begin; break; }                                                    \
        const int64_t len_row = written - row_begin;                                                 \
        if (len_row > most) most = len_row;                                                          \
        if (o_count) o_count[v] = len_row;                                                           \
    }                                                                                                \
    out->next = v;                                                                                   \
    out->written = written;                                                                          \
    out->occupancy = occupancy;                                                                      \
    out->most = most;                                                                                \
    return written;                                                                                  \
}

static void sort_keys(int64_t *a, int64_t n) {
    if (n <= 32) {  /* insertion sort: rows are short */
        for (int64_t i = 1; i < n; ++i) {
            const int64_t t = a[i];
            int64_t j = i - 1;
            while (j >= 0 && a[j] > t) { a[j + 1] = a[j]; --j; }
            a[j + 1] = t;
        }
        return;
    }
    /* heapsort: O(n log n) for the long rows of clustered or coincident points */
    for (int64_t start = n / 2 - 1; start >= 0; --start) {
        int64_t root = start;
        for (;;) {
            int64_t child = 2 * root + 1;
            if (child >= n) break;
            if (child + 1 < n && a[child] < a[child + 1]) ++child;
            if (a[root] >= a[child]) break;
            const int64_t t = a[root]; a[root] = a[child]; a[child] = t;
            root = child;
        }
    }
    for (int64_t last = n - 1; last > 0; --last) {
        const int64_t t = a[0]; a[0] = a[last]; a[last] = t;
        int64_t root = 0;
        for (;;) {
            int64_t child = 2 * root + 1;
            if (child >= last) break;
            if (child + 1 < last && a[child] < a[child + 1]) ++child;
            if (a[root] >= a[child]) break;
            const int64_t u = a[root]; a[root] = a[child]; a[child] = u;
            root = child;
        }
    }
}

/* Rows of a traversal (row p: `counts[p]` neighbors in `other`, the center being original index
 * `order[p]`) placed in ascending center order, each row sorted: the lexicographic (center,
 * neighbor) list, written to out_center and out_other. Returns 0, or -1 if memory ran out. */
int64_t rdpe_place_rows(int64_t num, const int64_t *restrict counts, const int64_t *restrict order,
                        const int64_t *restrict other, int64_t *restrict out_center, int64_t *restrict out_other) {
    int64_t *dest = (int64_t *)malloc(sizeof(int64_t) * (size_t)(num > 0 ? num : 1));
    if (!dest) return -1;
    for (int64_t p = 0; p < num; ++p) dest[order[p]] = counts[p];
    int64_t at = 0;
    for (int64_t i = 0; i < num; ++i) {  /* counts by center -> first slot of each center, and the centers */
        const int64_t n = dest[i];
        dest[i] = at;
        for (int64_t t = 0; t < n; ++t) out_center[at + t] = i;
        at += n;
    }
    int64_t src = 0;
    for (int64_t p = 0; p < num; ++p) {
        const int64_t n = counts[p];
        int64_t *row = out_other + dest[order[p]];
        memcpy(row, other + src, sizeof(int64_t) * (size_t)n);
        sort_keys(row, n);
        src += n;
    }
    free(dest);
    return 0;
}

DEFINE_PAIRS(rdpe_pairs_f32, float, fmaf)
DEFINE_PAIRS(rdpe_pairs_f64, double, fma)

/* pair_list's candidate test (pairs.py, _test_candidates) in C: centers visited in order (`visit`,
 * or 0..num-1), each center's `runs` runs [start, start + count) of sorted positions tested in
 * order with the same arithmetic as the torch code; a full list drops the center itself. Writes
 * order[center], order[other] and dist2 of the pairs kept; returns the pairs written and sets
 * *next to the first visit index not written (rows are written whole). */
#define DEFINE_RUN_PAIRS(NAME, T, FMA)                                                                  \
int64_t NAME(int64_t dim, int64_t num, const T *restrict pos, const int32_t *restrict start,             \
             const int32_t *restrict count, int64_t runs, const int64_t *restrict visit,                 \
             const int64_t *restrict periodic, const double *restrict lengths, double radius2,          \
             int64_t half, int64_t fused, const int64_t *restrict order, int64_t capacity,              \
             int64_t *restrict first, int64_t *restrict second, T *restrict dist2_out,                   \
             int64_t *restrict next) {                                                                  \
    const T r2 = (T)radius2;                                                                         \
    const int w0 = (int)periodic[0], w1 = (int)periodic[1], w2 = dim == 3 ? (int)periodic[2] : 0;     \
    const T len0 = (T)lengths[0], len1 = (T)lengths[1], len2 = dim == 3 ? (T)lengths[2] : (T)1;       \
    int64_t written = 0, k = *next;                                                                  \
    for (; k < num; ++k) {                                                                           \
        const int64_t c = visit ? visit[k] : k;                                                      \
        const T *xi = pos + c * dim;                                                                 \
        const int64_t row_begin = written;                                                           \
        int full = 0;                                                                                \
        for (int64_t j = 0; j < runs && !full; ++j) {                                                \
            const int64_t s = start[c * runs + j], e = s + count[c * runs + j];                      \
            for (int64_t o = s; o < e; ++o) {                                                        \
                if (!half && o == c) continue;                                                       \
                const T *xj = pos + o * dim;                                                         \
                T d = xj[0] - xi[0];                                                                 \
                if (w0) d = d - len0 * (T)floor((double)(d / len0 + (T)0.5));                        \
                T dist2 = d * d;                                                                     \
                d = xj[1] - xi[1];                                                                   \
                if (w1) d = d - len1 * (T)floor((double)(d / len1 + (T)0.5));                        \
                dist2 = fused ? FMA(d, d, dist2) : dist2 + d * d;                                    \
                if (dim == 3) {                                                                      \
                    d = xj[2] - xi[2];                                                               \
                    if (w2) d = d - len2 * (T)floor((double)(d / len2 + (T)0.5));                    \
                    dist2 = fused ? FMA(d, d, dist2) : dist2 + d * d;                                \
                }                                                                                    \
                if (!(dist2 < r2)) continue;                                                         \
                if (written >= capacity) { full = 1; break; }                                        \
                first[written] = order[c];                                                           \
                second[written] = order[o];                                                          \
                dist2_out[written] = dist2;                                                          \
                ++written;                                                                           \
            }                                                                                        \
        }                                                                                            \
        if (full) { written = row_begin; break; }                                                    \
    }                                                                                                \
    *next = k;                                                                                       \
    return written;                                                                                  \
}

DEFINE_RUN_PAIRS(rdpe_run_pairs_f32, float, fmaf)
DEFINE_RUN_PAIRS(rdpe_run_pairs_f64, double, fma)

/* The version of this interface (checked by the loader against the Python side). */
int64_t rdpe_cpu_loop_version(void) { return 3; }
