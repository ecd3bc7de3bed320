#include "impairment.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <sstream>
#include <string>

namespace knotcast::net {

namespace {

// A number with an optional unit suffix (ms, kbit, mbit); false when it does not parse.
bool ParseValue(const std::string& text, const std::string& unit, double scale, double* out) {
  std::string t = text;
  if (!unit.empty() && t.size() > unit.size() && t.compare(t.size() - unit.size(), unit.size(), unit) == 0)
    t.resize(t.size() - unit.size());
  else if (!unit.empty() && unit == "kbit" && t.size() > 4 && t.compare(t.size() - 4, 4, "mbit") == 0)
    t.resize(t.size() - 4), scale *= 1000;
  // A plain decimal only: strtod also takes 0x10, 1e3, inf and leading blanks.
  bool digit = false, point = false;
  for (size_t i = 0; i < t.size(); ++i) {
    if (t[i] >= '0' && t[i] <= '9') digit = true;
    else if (t[i] == '.' && !point) point = true;
    else return false;
  }
  if (!digit) return false;
  char* end = nullptr;
  const double v = std::strtod(t.c_str(), &end);
  if (!end || *end != '\0' || !std::isfinite(v)) return false;
  *out = v * scale;
  return true;
}

}  // namespace

Status CheckImpairment(const Impairment& imp) {
  // Each test is written so that NaN fails it: a NaN delay or rate made every
  // datagram's departure time garbage (nothing was sent).
  auto share = [](double v) { return v >= 0 && v <= 1; };
  if (!share(imp.loss)) return InvalidArgument("impairment loss must be 0..1");
  if (!(imp.burst >= 1 && imp.burst <= 1000)) return InvalidArgument("impairment burst must be 1..1000");
  if (!share(imp.reorder)) return InvalidArgument("impairment reorder must be 0..1");
  if (!share(imp.duplicate)) return InvalidArgument("impairment duplicate must be 0..1");
  if (!(imp.delay_ms >= 0 && imp.delay_ms <= 10000)) return InvalidArgument("impairment delay_ms must be 0..10000");
  if (!(imp.jitter_ms >= 0 && imp.jitter_ms <= 10000)) return InvalidArgument("impairment jitter_ms must be 0..10000");
  if (!(imp.rate_kbps == 0 || (imp.rate_kbps >= 1 && imp.rate_kbps <= 1e7)))
    return InvalidArgument("impairment rate_kbps must be 0 (none) or 1..1e7");
  if (!share(imp.tamper)) return InvalidArgument("impairment tamper must be 0..1");
  return Status::Ok();
}

Result<Impairment> ParseImpairment(const std::string& spec) {
  Impairment imp;
  std::stringstream ss(spec);
  std::string item;
  while (std::getline(ss, item, ',')) {
    if (item.empty()) continue;
    const size_t eq = item.find('=');
    if (eq == std::string::npos) return InvalidArgument("impairment item without a value: " + item);
    const std::string key = item.substr(0, eq), value = item.substr(eq + 1);
    double v = 0;
    // The ranges are CheckImpairment's, below; a rate written out must be a
    // rate (its 0 means none only as the default), and the seed whole.
    bool ok = false, in_range = true;
    if (key == "loss") ok = ParseValue(value, "", 1, &v), imp.loss = v;
    else if (key == "burst") ok = ParseValue(value, "", 1, &v), imp.burst = v;
    else if (key == "reorder") ok = ParseValue(value, "", 1, &v), imp.reorder = v;
    else if (key == "dup") ok = ParseValue(value, "", 1, &v), imp.duplicate = v;
    else if (key == "delay") ok = ParseValue(value, "ms", 1, &v), imp.delay_ms = v;
    else if (key == "jitter") ok = ParseValue(value, "ms", 1, &v), imp.jitter_ms = v;
    else if (key == "rate") ok = ParseValue(value, "kbit", 1, &v), in_range = v >= 1, imp.rate_kbps = v;
    else if (key == "tamper") ok = ParseValue(value, "", 1, &v), imp.tamper = v;
    else if (key == "seed") ok = ParseValue(value, "", 1, &v), in_range = v >= 0 && v <= 1e15 && v == std::floor(v), imp.seed = in_range ? uint64_t(v) : 0;
    else return InvalidArgument("unknown impairment " + key + " (loss, burst, reorder, dup, delay, jitter, rate, tamper, seed)");
    if (!ok) return InvalidArgument("impairment " + key + ": not a number: " + value);
    if (!in_range) return InvalidArgument("impairment " + key + " out of range: " + value);
  }
  KNOTCAST_RETURN_IF_ERROR(CheckImpairment(imp));
  return imp;
}

std::vector<uint64_t> ImpairedLink::Schedule(size_t bytes, uint64_t now_us) {
  // Gilbert: a run of losses ends with probability 1 / burst; one starts
  // with the probability that makes the long-run loss imp_.loss.
  if (imp_.loss > 0) {
    const double end = 1.0 / std::max(1.0, imp_.burst);
    const double start = imp_.loss >= 1 ? 1.0 : std::min(1.0, imp_.loss * end / (1.0 - imp_.loss));
    bad_ = bad_ ? Uniform() >= end : Uniform() < start;
    if (bad_) {
      ++lost_;
      return {};
    }
  }
  double delay_us = imp_.delay_ms * 1000.0 + (imp_.jitter_ms > 0 ? Uniform() * imp_.jitter_ms * 1000.0 : 0.0);
  if (imp_.reorder > 0 && Uniform() < imp_.reorder) delay_us += 10000.0 + imp_.jitter_ms * 1000.0;  // behind the next ones
  uint64_t at = now_us + uint64_t(delay_us);
  if (imp_.rate_kbps > 0) {
    const uint64_t busy = uint64_t(double(bytes + kUdpIpOverhead) * 8.0 / (imp_.rate_kbps * 1000.0) * 1e6);
    at = std::max(at, link_free_us_);
    link_free_us_ = at + busy;
  }
  std::vector<uint64_t> out{at};
  if (imp_.duplicate > 0 && Uniform() < imp_.duplicate) out.push_back(at + 1000);
  return out;
}

}  // namespace knotcast::net
