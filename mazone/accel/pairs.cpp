// mazone's native pair kernels: the path leader, right-of-way, emergency-brake and collision tests
// over every car's K control neighbours, as torch operators (``torch.ops.mazone_native.*``).
//
// They compute exactly what the reference ``mazone.accel.reference.ReferencePairOps`` computes on
// its pair tensors, with the same IEEE single-precision operations
// in the same order (built with -ffp-contract=off and without -ffast-math: no fused multiply-adds,
// no reassociation), so the decisions are bit for bit the torch code's. What differs is the loop:
// one pass over the pairs, the neighbour's values gathered once and every intermediate kept in
// registers (torch writes a [K, W, V] tensor per intermediate; inductor's fused loop is scalar),
// vectorized over the cars with ``#pragma omp simd`` and split over torch's intra-op threads.
//
// Layout: N = W * V car slots, flat row-major; ``idx`` [K, N] the neighbour's slot within its world
// (int64), ``valid`` [K, N] bool; per-car tensors [N]; the conflict tables [R, R].

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <tuple>
#include <type_traits>
#include <vector>

namespace {

using at::Tensor;

constexpr float kInf = 1e6f;  // mazone.core.tensor_ops.INF
// Bit fields: the cars' flags (row: waiting | committed | can_stop; brake: yielding) and the
// conflict table (exists | tie | the neighbour's route has priority).
constexpr int32_t kWaiting = 1, kCommitted = 2, kCanStop = 4;
constexpr int32_t kExists = 1, kTie = 2, kPriority = 4;
constexpr int64_t kChunk = 512;  // cars per block (its accumulators stay in L1)

void check_cars(const Tensor& t, int64_t n, at::ScalarType dtype, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), "mazone pair kernel: ", name, " must be a CPU tensor");
  TORCH_CHECK(t.scalar_type() == dtype, "mazone pair kernel: ", name, " has dtype ", t.scalar_type(),
              ", expected ", dtype);
  TORCH_CHECK(t.is_contiguous() && t.numel() == n, "mazone pair kernel: ", name, " must be contiguous with ", n,
              " elements (got ", t.sizes(), ")");
}

void check_pairs(const Tensor& idx, const Tensor& valid, int64_t v_n) {
  TORCH_CHECK(idx.dim() == 2 && idx.scalar_type() == at::kLong && idx.is_contiguous() && idx.device().is_cpu(),
              "mazone pair kernel: idx must be a contiguous int64 CPU tensor [K, N]");
  TORCH_CHECK(valid.sizes() == idx.sizes() && valid.scalar_type() == at::kBool && valid.is_contiguous(),
              "mazone pair kernel: valid must be a contiguous bool tensor of idx's shape");
  TORCH_CHECK(v_n > 0 && idx.size(1) % v_n == 0, "mazone pair kernel: N = ", idx.size(1),
              " is not a multiple of the ", v_n, " slots a world");
}

std::vector<int32_t> routes32(const Tensor& route, int64_t r_n) {
  const int64_t n_n = route.numel();
  const int64_t* p = route.data_ptr<int64_t>();
  std::vector<int32_t> out(n_n);
  for (int64_t n = 0; n < n_n; ++n) {
    TORCH_CHECK(p[n] >= 0 && p[n] < r_n, "mazone pair kernel: route ", p[n], " out of range [0, ", r_n, ")");
    out[n] = static_cast<int32_t>(p[n]);
  }
  return out;
}

// The neighbour's flat slot (w * V + idx) and the pair's validity of cars [b0, b0 + len) at
// neighbour rank k, as int32.
void pair_block(const int64_t* __restrict ik, const bool* __restrict vk, int64_t b0, int64_t len, int64_t v_n,
                int32_t* __restrict jb, int32_t* __restrict vb) {
  int32_t b = static_cast<int32_t>((b0 / v_n) * v_n);
  int64_t v = b0 % v_n;
  for (int64_t q = 0; q < len; ++q) {
    jb[q] = b + static_cast<int32_t>(ik[q]);
    vb[q] = vk[q] ? 1 : 0;
    if (++v == v_n) {
      v = 0;
      b += static_cast<int32_t>(v_n);
    }
  }
}

// collision.overlap_parts negated: boxes a and b (centre offset (dx, dy) of b from a, half
// lengths and widths, the headings' cos / sin) are apart along one of the four box axes, in closed
// form (|d . u| >= r_a(u) + r_b(u); touching boxes are apart). Branch-free (vectorizes in omp simd
// loops), the torch code's operations in its order.
inline int32_t boxes_apart(float dx, float dy, float hla, float hwa, float hlb, float hwb, float ca, float sa,
                           float cb, float sb) {
  float p = ca * cb + sa * sb;
  p = p < 0.0f ? -p : p;
  float q = sa * cb - ca * sb;
  q = q < 0.0f ? -q : q;
  float e1 = dx * ca + dy * sa, e2 = dy * ca - dx * sa, e3 = dx * cb + dy * sb, e4 = dy * cb - dx * sb;
  e1 = e1 < 0.0f ? -e1 : e1;
  e2 = e2 < 0.0f ? -e2 : e2;
  e3 = e3 < 0.0f ? -e3 : e3;
  e4 = e4 < 0.0f ? -e4 : e4;
  return static_cast<int32_t>(e1 >= hla + hlb * p + hwb * q) | static_cast<int32_t>(e2 >= hwa + hlb * q + hwb * p) |
         static_cast<int32_t>(e3 >= hlb + hla * p + hwa * q) | static_cast<int32_t>(e4 >= hwb + hla * q + hwa * p);
}

struct RowArgs {
  const int32_t* route;
  const float *s, *half, *go, *fast, *slow, *front, *wait;
  const int64_t* vid;
  const int32_t* flags;
  const int32_t* bits;
  const float *s_in, *s_out;
  int32_t rn;
  float gap, horizon;
};

// right_of_way's pair arithmetic for cars [b0, b0 + len) and one neighbour rank.
void row_block(const RowArgs& a, int64_t b0, int64_t len, const int32_t* __restrict jb,
               const int32_t* __restrict vb, int32_t* __restrict any_y, float* __restrict zone) {
  const int32_t* __restrict rt = a.route;
  const float* __restrict s_p = a.s;
  const float* __restrict half_p = a.half;
  const float* __restrict go_p = a.go;
  const float* __restrict fast_p = a.fast;
  const float* __restrict slow_p = a.slow;
  const float* __restrict front_p = a.front;
  const float* __restrict wait_p = a.wait;
  const int64_t* __restrict vid_p = a.vid;
  const int32_t* __restrict fl = a.flags;
  const int32_t* __restrict bits = a.bits;
  const float* __restrict s_in_p = a.s_in;
  const float* __restrict s_out_p = a.s_out;
  const int32_t rn = a.rn;
  const float gap = a.gap, horizon = a.horizon;
#pragma omp simd
  for (int64_t q = 0; q < len; ++q) {
    const int64_t i = b0 + q;
    const int32_t j = jb[q];
    const int32_t ri = rt[i], rj = rt[j];
    const int32_t lin = ri * rn + rj, lin_t = rj * rn + ri;
    const int32_t tb = bits[lin];
    const int32_t exists = tb & vb[q] & kExists;
    const float s_in_i = s_in_p[lin], s_out_i = s_out_p[lin];
    const float s_in_j = s_in_p[lin_t], s_out_j = s_out_p[lin_t];
    const float s_i = s_p[i], half_i = half_p[i], s_j = s_p[j], half_j = half_p[j];
    const float go_i = go_p[i];
    float d = s_in_i - (s_i + half_i);
    const float t_i_in = (d < 0.0f ? 0.0f : d) / go_i;
    d = s_out_i + half_i - s_i;
    const float t_i_out = (d < 0.0f ? 0.0f : d) / go_i;
    d = s_in_j - (s_j + half_j);
    const float t_j_in = (d < 0.0f ? 0.0f : d) / fast_p[j];
    d = s_out_j + half_j - s_j;
    const float t_j_out = (d < 0.0f ? 0.0f : d) / slow_p[j];
    const int32_t overlap = static_cast<int32_t>(t_i_in < t_j_out + gap) & static_cast<int32_t>(t_j_in < t_i_out + gap);
    const int32_t first_j = (front_p[j] - 2.0f * half_j) > (s_in_j - s_j);
    const int32_t pending =
        static_cast<int32_t>(s_j - half_j < s_out_j + 1.0f) & static_cast<int32_t>(t_j_in < horizon) & first_j;
    const float w_i = wait_p[i], w_j = wait_p[j];
    const float dw = w_j - w_i;
    const int32_t earlier_j = static_cast<int32_t>(w_j > w_i + 1e-3f) |
                              (static_cast<int32_t>((dw < 0.0f ? -dw : dw) <= 1e-3f) & static_cast<int32_t>(vid_p[j] < vid_p[i]));
    const int32_t fi = fl[i], fj = fl[j];
    const int32_t by_table = (tb & kPriority) != 0;
    const int32_t tie = ((tb & kTie) != 0) | ((fi & fj & kWaiting) != 0);
    const int32_t j_prior = (tie ? earlier_j : by_table) | static_cast<int32_t>((fj & kCommitted) != 0);
    const int32_t yields = pending & overlap & j_prior;
    const int32_t occupied =
        static_cast<int32_t>(s_j + half_j > s_in_j - 0.5f) & static_cast<int32_t>(s_j - half_j < s_out_j + 0.5f);
    const int32_t before = s_i + half_i < s_in_i - 0.5f;
    const int32_t hold_i = static_cast<int32_t>((fi & kCommitted) != 0) | static_cast<int32_t>((fi & kCanStop) == 0);
    const int32_t blocked = occupied & before & hold_i;
    any_y[q] |= exists & yields;
    const float zq = (exists & blocked) ? s_in_i : kInf;
    zone[q] = zq < zone[q] ? zq : zone[q];
  }
}

struct BrakeArgs {
  const float *x, *y, *c, *s, *v, *vs, *w, *r, *hl, *hw;
  const int32_t *route, *yielding, *exists;
  int32_t rn;
  float m, hor;
};

// emergency_brake's pair arithmetic for cars [b0, b0 + len) and one neighbour rank.
template <bool kCross>
void brake_block(const BrakeArgs& a, int64_t b0, int64_t len, const int32_t* __restrict jb,
                 const int32_t* __restrict vb, int32_t* __restrict hit) {
  const float* __restrict x_p = a.x;
  const float* __restrict y_p = a.y;
  const float* __restrict c_p = a.c;
  const float* __restrict s_p = a.s;
  const float* __restrict v_p = a.v;
  const float* __restrict vs_p = a.vs;
  const float* __restrict w_p = a.w;
  const float* __restrict r_p = a.r;
  const float* __restrict hl_p = a.hl;
  const float* __restrict hw_p = a.hw;
  const int32_t* __restrict rt = a.route;
  const int32_t* __restrict yl = a.yielding;
  const int32_t* __restrict ext = a.exists;
  const int32_t rn = a.rn;
  const float m = a.m, hor = a.hor;
#pragma omp simd
  for (int64_t q = 0; q < len; ++q) {
    const int64_t i = b0 + q;
    const int32_t j = jb[q];
    const float c_i = c_p[i], s_i = s_p[i], c_j = c_p[j], s_j = s_p[j];
    const float v_j = v_p[j], vs_i = vs_p[i];
    const float px = x_p[j] - x_p[i];
    const float py = y_p[j] - y_p[i];
    const float rvx = v_j * c_j - vs_i * c_i;
    const float rvy = v_j * s_j - vs_i * s_i;
    const float dot = px * rvx + py * rvy;
    float den = rvx * rvx + rvy * rvy;
    den = den < 1e-6f ? 1e-6f : den;
    float t = -dot / den;
    t = t < 0.0f ? 0.0f : t;
    t = t > hor ? hor : t;
    const float dx = rvx * t + px, dy = rvy * t + py;
    const float reach = (w_p[j] + w_p[i]) / 2.0f + m;
    const int32_t ahead = px * c_i + py * s_i > 0.0f;
    const int32_t closing = ahead & static_cast<int32_t>(dot < 0.0f) & vb[q];
    const float d2 = dx * dx + dy * dy;
    int32_t threat = static_cast<int32_t>(d2 < reach * reach) & closing;
    if (kCross) {
      const float near = (r_p[j] + r_p[i]) + m;
      const int32_t cand = closing & static_cast<int32_t>(d2 < near * near);
      const float cross = s_j * c_i - c_j * s_i;
      const int32_t ok = ext[rt[i] * rn + rt[j]] & static_cast<int32_t>((cross < 0.0f ? -cross : cross) > 0.5f) &
                         static_cast<int32_t>(v_j > 0.5f) & (yl[j] ^ 1);
      const int32_t apart = boxes_apart(dx, dy, hl_p[i] + m, hw_p[i] + m, hl_p[j], hw_p[j], c_i, s_i, c_j, s_j);
      threat |= cand & ok & (apart ^ 1);
    }
    hit[q] |= threat;
  }
}

// right_of_way's pair part: for every car, whether it yields to one of its neighbours (before
// ``& deciding``) and the entry of the nearest conflict zone it is blocked by (INF: none).
std::tuple<Tensor, Tensor> row_pairs(const Tensor& idx, const Tensor& valid, const Tensor& route, const Tensor& s,
                                     const Tensor& half, const Tensor& v_go, const Tensor& v_fast,
                                     const Tensor& v_slow, const Tensor& d_front, const Tensor& wait,
                                     const Tensor& vid, const Tensor& waiting, const Tensor& committed,
                                     const Tensor& can_stop, const Tensor& c_exists, const Tensor& c_s_in,
                                     const Tensor& c_s_out, const Tensor& c_tie, const Tensor& c_prio, int64_t v_n,
                                     double gap_margin, double yield_horizon) {
  check_pairs(idx, valid, v_n);
  const int64_t k_n = idx.size(0), n_n = idx.size(1);
  check_cars(route, n_n, at::kLong, "route");
  check_cars(vid, n_n, at::kLong, "vid");
  const Tensor* floats[] = {&s, &half, &v_go, &v_fast, &v_slow, &d_front, &wait};
  const char* names[] = {"s", "half", "v_go", "v_fast", "v_slow", "d_front", "wait"};
  for (int i = 0; i < 7; ++i) check_cars(*floats[i], n_n, at::kFloat, names[i]);
  check_cars(waiting, n_n, at::kBool, "waiting");
  check_cars(committed, n_n, at::kBool, "committed");
  check_cars(can_stop, n_n, at::kBool, "can_stop");
  const int64_t r_n = c_exists.dim() == 2 ? c_exists.size(0) : -1;
  TORCH_CHECK(r_n > 0 && c_exists.size(1) == r_n, "mazone pair kernel: conflicts.exists must be [R, R]");
  const Tensor* tables[] = {&c_exists, &c_s_in, &c_s_out, &c_tie, &c_prio};
  const char* tnames[] = {"exists", "s_in", "s_out", "tie", "b_has_priority"};
  const at::ScalarType ttypes[] = {at::kBool, at::kFloat, at::kFloat, at::kBool, at::kBool};
  for (int i = 0; i < 5; ++i) check_cars(*tables[i], r_n * r_n, ttypes[i], tnames[i]);

  std::vector<int32_t> bits(r_n * r_n), flags(n_n);
  const bool *ep = c_exists.data_ptr<bool>(), *tp = c_tie.data_ptr<bool>(), *pp = c_prio.data_ptr<bool>();
  for (int64_t i = 0; i < r_n * r_n; ++i) bits[i] = (ep[i] ? kExists : 0) | (tp[i] ? kTie : 0) | (pp[i] ? kPriority : 0);
  const bool *wt = waiting.data_ptr<bool>(), *cm = committed.data_ptr<bool>(), *cs = can_stop.data_ptr<bool>();
  for (int64_t n = 0; n < n_n; ++n) flags[n] = (wt[n] ? kWaiting : 0) | (cm[n] ? kCommitted : 0) | (cs[n] ? kCanStop : 0);
  const std::vector<int32_t> rt = routes32(route, r_n);

  RowArgs a{rt.data(), s.data_ptr<float>(), half.data_ptr<float>(), v_go.data_ptr<float>(), v_fast.data_ptr<float>(),
            v_slow.data_ptr<float>(), d_front.data_ptr<float>(), wait.data_ptr<float>(), vid.data_ptr<int64_t>(),
            flags.data(), bits.data(), c_s_in.data_ptr<float>(), c_s_out.data_ptr<float>(), static_cast<int32_t>(r_n),
            static_cast<float>(gap_margin), static_cast<float>(yield_horizon)};
  Tensor yields_out = at::empty({n_n}, s.options().dtype(at::kBool));
  Tensor zone_out = at::empty({n_n}, s.options());
  const int64_t* idx_p = idx.data_ptr<int64_t>();
  const bool* valid_p = valid.data_ptr<bool>();
  bool* y_out = yields_out.data_ptr<bool>();
  float* z_out = zone_out.data_ptr<float>();
  at::parallel_for(0, n_n, kChunk, [&](int64_t begin, int64_t end) {
    int32_t jb[kChunk], vb[kChunk], any_y[kChunk];
    float zone[kChunk];
    for (int64_t b0 = begin; b0 < end; b0 += kChunk) {
      const int64_t len = std::min(end, b0 + kChunk) - b0;
      for (int64_t q = 0; q < len; ++q) {
        any_y[q] = 0;
        zone[q] = kInf;
      }
      for (int64_t k = 0; k < k_n; ++k) {
        pair_block(idx_p + k * n_n + b0, valid_p + k * n_n + b0, b0, len, v_n, jb, vb);
        row_block(a, b0, len, jb, vb, any_y, zone);
      }
      for (int64_t q = 0; q < len; ++q) {
        y_out[b0 + q] = any_y[q] != 0;
        z_out[b0 + q] = zone[q];
      }
    }
  });
  return {yields_out, zone_out};
}

// emergency_brake's pair part: whether a neighbour ahead closes in within the horizon (the centre
// check) or, with ``crossing``, a crossing neighbour's box comes within the margin of the car's.
Tensor brake_pairs(const Tensor& idx, const Tensor& valid, const Tensor& x, const Tensor& y, const Tensor& c,
                   const Tensor& sn, const Tensor& speed, const Tensor& v_self, const Tensor& width,
                   const Tensor& radius, const Tensor& half_l, const Tensor& half_w, const Tensor& route,
                   const Tensor& yielding, const Tensor& c_exists, int64_t v_n, double margin, double horizon,
                   bool crossing) {
  check_pairs(idx, valid, v_n);
  const int64_t k_n = idx.size(0), n_n = idx.size(1);
  const Tensor* floats[] = {&x, &y, &c, &sn, &speed, &v_self, &width, &radius, &half_l, &half_w};
  const char* names[] = {"x", "y", "cos", "sin", "speed", "v_self", "width", "radius", "half_l", "half_w"};
  for (int i = 0; i < 10; ++i) check_cars(*floats[i], n_n, at::kFloat, names[i]);
  if (crossing) {
    check_cars(route, n_n, at::kLong, "route");
    check_cars(yielding, n_n, at::kBool, "yielding");
  }
  // The crossing test's inputs (route, yielding, the conflict table) are read only with ``crossing``.
  int64_t r_n = 0;
  std::vector<int32_t> ex, yl, rt;
  if (crossing) {
    r_n = c_exists.dim() == 2 ? c_exists.size(0) : -1;
    TORCH_CHECK(r_n > 0 && c_exists.size(1) == r_n, "mazone pair kernel: conflicts.exists must be [R, R]");
    check_cars(c_exists, r_n * r_n, at::kBool, "exists");
    ex.resize(r_n * r_n);
    yl.resize(n_n);
    for (int64_t i = 0; i < r_n * r_n; ++i) ex[i] = c_exists.data_ptr<bool>()[i] ? 1 : 0;
    for (int64_t n = 0; n < n_n; ++n) yl[n] = yielding.data_ptr<bool>()[n] ? 1 : 0;
    rt = routes32(route, r_n);
  }

  BrakeArgs a{x.data_ptr<float>(), y.data_ptr<float>(), c.data_ptr<float>(), sn.data_ptr<float>(),
              speed.data_ptr<float>(), v_self.data_ptr<float>(), width.data_ptr<float>(), radius.data_ptr<float>(),
              half_l.data_ptr<float>(), half_w.data_ptr<float>(), rt.data(), yl.data(), ex.data(),
              static_cast<int32_t>(r_n), static_cast<float>(margin), static_cast<float>(horizon)};
  Tensor out = at::empty({n_n}, x.options().dtype(at::kBool));
  const int64_t* idx_p = idx.data_ptr<int64_t>();
  const bool* valid_p = valid.data_ptr<bool>();
  bool* o_p = out.data_ptr<bool>();
  at::parallel_for(0, n_n, kChunk, [&](int64_t begin, int64_t end) {
    int32_t jb[kChunk], vb[kChunk], hit[kChunk];
    for (int64_t b0 = begin; b0 < end; b0 += kChunk) {
      const int64_t len = std::min(end, b0 + kChunk) - b0;
      for (int64_t q = 0; q < len; ++q) hit[q] = 0;
      for (int64_t k = 0; k < k_n; ++k) {
        pair_block(idx_p + k * n_n + b0, valid_p + k * n_n + b0, b0, len, v_n, jb, vb);
        if (crossing) {
          brake_block<true>(a, b0, len, jb, vb, hit);
        } else {
          brake_block<false>(a, b0, len, jb, vb, hit);
        }
      }
      for (int64_t q = 0; q < len; ++q) o_p[b0 + q] = hit[q] != 0;
    }
  });
  return out;
}

// path_leader's pair arithmetic for cars [b0, b0 + len) and neighbour rank k.
void leader_block(int64_t b0, int64_t len, int32_t k, const int32_t* __restrict jb, const int32_t* __restrict vb,
                  const int32_t* __restrict rq_p, const int32_t* __restrict ln_p, const int32_t* __restrict lnp_p,
                  const int32_t* __restrict rt_p, const float* __restrict loc_p, const float* __restrict locp_p,
                  const float* __restrict rear_p, const float* __restrict s_a, const float* __restrict off,
                  const float* __restrict until, int32_t ln_n, int32_t rn, float* __restrict best,
                  int32_t* __restrict kbest) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
#pragma omp simd
  for (int64_t q = 0; q < len; ++q) {
    const int64_t i = b0 + q;
    const int32_t j = jb[q];
    const int32_t r = rq_p[i];
    const float a = off[r * ln_n + ln_p[j]] + loc_p[j];
    const float b = off[r * ln_n + lnp_p[j]] + locp_p[j];
    const float c = rear_p[j] < until[r * rn + rt_p[j]] ? s_a[j] : nan;
    const float sq = a != a ? (b != b ? c : b) : a;
    const float d = sq - s_a[i];
    const int32_t ok = vb[q] & static_cast<int32_t>(d == d) & static_cast<int32_t>(d > 0.0f);
    const float cand = ok ? d : kInf;
    const int32_t better = cand < best[q];
    best[q] = better ? cand : best[q];
    kbest[q] = better ? k : kbest[q];
  }
}

// path_positions + leader: every neighbour's arc length along the car's route ``route_q`` (its
// lane's offset on that route plus its distance along the lane; else the same for the lane a
// lane change comes from; else, while the two routes still share their first lane, its own arc
// length; else none) and the nearest neighbour ahead: ``(d_front [N], k_front [N])``, the centre
// distance (INF: none) and the neighbour rank (the first of equal ones; 0 when none).
std::tuple<Tensor, Tensor> path_leader(const Tensor& idx, const Tensor& valid, const Tensor& lane,
                                       const Tensor& local, const Tensor& lane_p, const Tensor& local_p,
                                       const Tensor& changing, const Tensor& route, const Tensor& route_q,
                                       const Tensor& s, const Tensor& length, const Tensor& lane_offset,
                                       const Tensor& shared_until, int64_t v_n) {
  check_pairs(idx, valid, v_n);
  const int64_t k_n = idx.size(0), n_n = idx.size(1);
  check_cars(lane, n_n, at::kLong, "lane");
  check_cars(lane_p, n_n, at::kLong, "lane_p");
  check_cars(route, n_n, at::kLong, "route");
  check_cars(route_q, n_n, at::kLong, "route_q");
  check_cars(changing, n_n, at::kBool, "changing");
  const Tensor* floats[] = {&local, &local_p, &s, &length};
  const char* names[] = {"local", "local_p", "s", "length"};
  for (int i = 0; i < 4; ++i) check_cars(*floats[i], n_n, at::kFloat, names[i]);
  TORCH_CHECK(lane_offset.dim() == 2 && shared_until.dim() == 2, "mazone pair kernel: lane_offset and shared_until must be 2-D");
  const int64_t r_n = lane_offset.size(0), l_n = lane_offset.size(1);
  check_cars(lane_offset, r_n * l_n, at::kFloat, "lane_offset");
  check_cars(shared_until, r_n * r_n, at::kFloat, "shared_until");
  const std::vector<int32_t> rt = routes32(route, r_n), rq = routes32(route_q, r_n);
  // Per car: its lanes (clamped to 0, as the torch code's lookups), its distances along them
  // (nan off the route's lanes / when not changing lanes) and its rear.
  std::vector<int32_t> ln(n_n), lnp(n_n);
  std::vector<float> loc(n_n), locp(n_n), rear(n_n);
  const int64_t *lane_a = lane.data_ptr<int64_t>(), *lane_pa = lane_p.data_ptr<int64_t>();
  const float *local_a = local.data_ptr<float>(), *local_pa = local_p.data_ptr<float>(), *s_a = s.data_ptr<float>(),
              *len_a = length.data_ptr<float>();
  const bool* ch = changing.data_ptr<bool>();
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int64_t n = 0; n < n_n; ++n) {
    TORCH_CHECK(lane_a[n] < l_n && lane_pa[n] < l_n, "mazone pair kernel: lane out of range");
    ln[n] = static_cast<int32_t>(lane_a[n] < 0 ? 0 : lane_a[n]);
    lnp[n] = static_cast<int32_t>(lane_pa[n] < 0 ? 0 : lane_pa[n]);
    loc[n] = lane_a[n] >= 0 ? local_a[n] : nan;
    locp[n] = (ch[n] && lane_pa[n] >= 0) ? local_pa[n] : nan;
    rear[n] = s_a[n] - len_a[n] / 2.0f;
  }
  Tensor d_out = at::empty({n_n}, s.options());
  Tensor k_out = at::empty({n_n}, route.options());
  const int64_t* idx_p = idx.data_ptr<int64_t>();
  const bool* valid_p = valid.data_ptr<bool>();
  const float *off = lane_offset.data_ptr<float>(), *until = shared_until.data_ptr<float>();
  float* d_p = d_out.data_ptr<float>();
  int64_t* k_p = k_out.data_ptr<int64_t>();
  const int32_t *ln_p = ln.data(), *lnp_p = lnp.data(), *rt_p = rt.data(), *rq_p = rq.data();
  const float *loc_p = loc.data(), *locp_p = locp.data(), *rear_p = rear.data();
  const int32_t ln_n = static_cast<int32_t>(l_n), rn = static_cast<int32_t>(r_n);
  at::parallel_for(0, n_n, kChunk, [&](int64_t begin, int64_t end) {
    int32_t jb[kChunk], vb[kChunk], kbest[kChunk];
    float best[kChunk];
    for (int64_t b0 = begin; b0 < end; b0 += kChunk) {
      const int64_t len = std::min(end, b0 + kChunk) - b0;
      for (int64_t q = 0; q < len; ++q) {
        best[q] = kInf;
        kbest[q] = 0;
      }
      for (int64_t k = 0; k < k_n; ++k) {
        pair_block(idx_p + k * n_n + b0, valid_p + k * n_n + b0, b0, len, v_n, jb, vb);
        leader_block(b0, len, static_cast<int32_t>(k), jb, vb, rq_p, ln_p, lnp_p, rt_p, loc_p, locp_p, rear_p, s_a, off,
                     until, ln_n, rn, best, kbest);
      }
      for (int64_t q = 0; q < len; ++q) {
        d_p[b0 + q] = best[q];
        k_p[b0 + q] = kbest[q];
      }
    }
  });
  return {d_out, k_out};
}

// neighbor_collisions: the cars whose box overlaps one of their (valid) neighbours' boxes, and
// the neighbours overlapped. Broad phase (bounding circles) on every pair, vectorized; the exact
// separating-axis test on the candidates (a fraction of a percent of the pairs) one by one.
// Worlds are never split between threads: a hit marks both cars of a pair, in one world.
Tensor collide_pairs(const Tensor& idx, const Tensor& valid, const Tensor& x, const Tensor& y, const Tensor& c,
                     const Tensor& sn, const Tensor& length, const Tensor& width, int64_t v_n) {
  check_pairs(idx, valid, v_n);
  const int64_t k_n = idx.size(0), n_n = idx.size(1), w_n = n_n / v_n;
  const Tensor* floats[] = {&x, &y, &c, &sn, &length, &width};
  const char* names[] = {"x", "y", "cos", "sin", "length", "width"};
  for (int i = 0; i < 6; ++i) check_cars(*floats[i], n_n, at::kFloat, names[i]);
  TORCH_CHECK(v_n <= kChunk, "mazone pair kernel: at most ", kChunk, " slots a world (got ", v_n, ")");
  const float *x_p = x.data_ptr<float>(), *y_p = y.data_ptr<float>(), *c_p = c.data_ptr<float>(),
              *s_p = sn.data_ptr<float>(), *l_p = length.data_ptr<float>(), *w_p = width.data_ptr<float>();
  std::vector<float> radius(n_n);
  for (int64_t n = 0; n < n_n; ++n) radius[n] = 0.5f * std::sqrt(l_p[n] * l_p[n] + w_p[n] * w_p[n]);
  const float* r_p = radius.data();
  Tensor out = at::empty({n_n}, x.options().dtype(at::kBool));
  const int64_t* idx_p = idx.data_ptr<int64_t>();
  const bool* valid_p = valid.data_ptr<bool>();
  bool* o_p = out.data_ptr<bool>();
  const int64_t per = std::max<int64_t>(1, kChunk / v_n);  // worlds a block
  at::parallel_for(0, w_n, per, [&](int64_t w_begin, int64_t w_end) {
    int32_t jb[kChunk], vb[kChunk], cand[kChunk], hit[kChunk];
    for (int64_t w0 = w_begin; w0 < w_end; w0 += per) {
      const int64_t b0 = w0 * v_n, len = (std::min(w_end, w0 + per) - w0) * v_n;
      for (int64_t q = 0; q < len; ++q) hit[q] = 0;
      for (int64_t k = 0; k < k_n; ++k) {
        pair_block(idx_p + k * n_n + b0, valid_p + k * n_n + b0, b0, len, v_n, jb, vb);
#pragma omp simd
        for (int64_t q = 0; q < len; ++q) {
          const int64_t i = b0 + q;
          const int32_t j = jb[q];
          const float dx = x_p[j] - x_p[i], dy = y_p[j] - y_p[i];
          const float reach = r_p[j] + r_p[i];
          cand[q] = vb[q] & static_cast<int32_t>(dx * dx + dy * dy < reach * reach);
        }
        for (int64_t q = 0; q < len; ++q) {
          if (!cand[q]) continue;
          const int64_t i = b0 + q;
          const int32_t j = jb[q];
          const float dx = x_p[j] - x_p[i], dy = y_p[j] - y_p[i];
          const float c_i = c_p[i], s_i = s_p[i], c_j = c_p[j], s_j = s_p[j];
          if (!boxes_apart(dx, dy, l_p[i] / 2.0f, w_p[i] / 2.0f, l_p[j] / 2.0f, w_p[j] / 2.0f, c_i, s_i, c_j, s_j)) {
            hit[q] = 1;
            hit[j - b0] = 1;
          }
        }
      }
      for (int64_t q = 0; q < len; ++q) o_p[b0 + q] = hit[q] != 0;
    }
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(mazone_native, m) {
  m.def(
      "row_pairs(Tensor idx, Tensor valid, Tensor route, Tensor s, Tensor half, Tensor v_go, Tensor v_fast, "
      "Tensor v_slow, Tensor d_front, Tensor wait, Tensor vid, Tensor waiting, Tensor committed, Tensor can_stop, "
      "Tensor c_exists, Tensor c_s_in, Tensor c_s_out, Tensor c_tie, Tensor c_prio, int v_n, float gap_margin, "
      "float yield_horizon) -> (Tensor, Tensor)");
  m.def(
      "brake_pairs(Tensor idx, Tensor valid, Tensor x, Tensor y, Tensor c, Tensor s, Tensor speed, Tensor v_self, "
      "Tensor width, Tensor radius, Tensor half_l, Tensor half_w, Tensor route, Tensor yielding, Tensor c_exists, "
      "int v_n, float margin, float horizon, bool crossing) -> Tensor");
  m.def(
      "path_leader(Tensor idx, Tensor valid, Tensor lane, Tensor local, Tensor lane_p, Tensor local_p, "
      "Tensor changing, Tensor route, Tensor route_q, Tensor s, Tensor length, Tensor lane_offset, "
      "Tensor shared_until, int v_n) -> (Tensor, Tensor)");
  m.def(
      "collide_pairs(Tensor idx, Tensor valid, Tensor x, Tensor y, Tensor c, Tensor s, Tensor length, "
      "Tensor width, int v_n) -> Tensor");
}

TORCH_LIBRARY_IMPL(mazone_native, CPU, m) {
  m.impl("row_pairs", &row_pairs);
  m.impl("brake_pairs", &brake_pairs);
  m.impl("collide_pairs", &collide_pairs);
  m.impl("path_leader", &path_leader);
}
