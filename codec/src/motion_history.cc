#include "motion_history.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace knotcast {

void MotionHistory::Add(const std::vector<IntPoint>& motion, uint32_t span) {
  if (!motions_.empty() && motions_.back().size() != motion.size()) Clear();
  motions_.push_back(motion);
  spans_.push_back(span);
  if (motions_.size() > kMaxMotionHistory) motions_.pop_front(), spans_.pop_front();
  basis_valid_ = false;
}

std::vector<std::vector<int32_t>> MotionHistory::Basis(size_t count) const {
  if (!basis_valid_) basis_ = ComputeBasis(kMaxSubspace), basis_valid_ = true;
  return std::vector<std::vector<int32_t>>(basis_.begin(), basis_.begin() + std::min(count, basis_.size()));
}

namespace {

// Eigenvalues (descending) and eigenvectors (columns of v) of the symmetric
// h x h matrix a, by cyclic Jacobi rotations in a fixed order.
void Jacobi(std::vector<double> a, size_t h, std::vector<double>* values, std::vector<double>* v) {
  v->assign(h * h, 0.0);
  for (size_t i = 0; i < h; ++i) (*v)[i * h + i] = 1.0;
  for (int sweep = 0; sweep < 50; ++sweep) {
    double off = 0, diag = 0;
    for (size_t p = 0; p < h; ++p)
      for (size_t q = 0; q < h; ++q) (p == q ? diag : off) += a[p * h + q] * a[p * h + q];
    if (off <= 1e-22 * diag) break;
    for (size_t p = 0; p + 1 < h; ++p) {
      for (size_t q = p + 1; q < h; ++q) {
        const double apq = a[p * h + q];
        if (apq == 0.0) continue;
        const double theta = (a[q * h + q] - a[p * h + p]) / (2.0 * apq);
        const double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (size_t k = 0; k < h; ++k) {  // columns p and q
          const double akp = a[k * h + p], akq = a[k * h + q];
          a[k * h + p] = c * akp - s * akq;
          a[k * h + q] = s * akp + c * akq;
        }
        for (size_t k = 0; k < h; ++k) {  // rows p and q
          const double apk = a[p * h + k], aqk = a[q * h + k];
          a[p * h + k] = c * apk - s * aqk;
          a[q * h + k] = s * apk + c * aqk;
        }
        for (size_t k = 0; k < h; ++k) {
          const double vkp = (*v)[k * h + p], vkq = (*v)[k * h + q];
          (*v)[k * h + p] = c * vkp - s * vkq;
          (*v)[k * h + q] = s * vkp + c * vkq;
        }
      }
    }
  }
  values->resize(h);
  for (size_t i = 0; i < h; ++i) (*values)[i] = a[i * h + i];
}

}  // namespace

std::vector<std::vector<int32_t>> MotionHistory::ComputeBasis(size_t count) const {
  std::vector<std::vector<int32_t>> basis;
  const size_t h = motions_.size();
  if (h == 0 || count == 0) return basis;
  const size_t n = motions_.front().size();
  // The Gram matrix of the motions: exact integers (|d| < 2^18, 2n <= 2^11).
  std::vector<double> gram(h * h);
  for (size_t a = 0; a < h; ++a)
    for (size_t b = a; b < h; ++b) {
      int64_t g = 0;
      for (size_t i = 0; i < n; ++i)
        g += int64_t(motions_[a][i].x) * motions_[b][i].x + int64_t(motions_[a][i].y) * motions_[b][i].y;
      gram[a * h + b] = gram[b * h + a] = double(g);
    }
  std::vector<double> values, vectors;
  Jacobi(gram, h, &values, &vectors);
  std::vector<size_t> order(h);
  std::iota(order.begin(), order.end(), size_t{0});
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return values[a] > values[b]; });
  const double largest = values[order[0]];
  // Directions of less than a thousandth of the strongest's energy, or of
  // less than a quarter pixel in all, are noise or rounding: not used.
  const double floor = std::max(1e-3 * largest, 4.0);
  std::vector<double> u(2 * n);
  for (size_t k = 0; k < std::min(count, h); ++k) {
    const size_t j = order[k];
    if (!(values[j] > floor)) break;
    std::fill(u.begin(), u.end(), 0.0);
    for (size_t a = 0; a < h; ++a) {
      const double w = vectors[a * h + j];
      for (size_t i = 0; i < n; ++i) u[2 * i] += w * motions_[a][i].x, u[2 * i + 1] += w * motions_[a][i].y;
    }
    double norm = 0;
    for (double x : u) norm += x * x;
    norm = std::sqrt(norm);
    if (!(norm > 0)) break;
    std::vector<int32_t> q(2 * n);
    for (size_t i = 0; i < 2 * n; ++i) q[i] = static_cast<int32_t>(std::lround(u[i] / norm * (1 << kBasisBits)));
    basis.push_back(std::move(q));
  }
  return basis;
}

}  // namespace knotcast
