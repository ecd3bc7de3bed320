// The command line's small parts shared by the `knotcast` commands: options,
// numbers in a range, one-line failures.
#ifndef KNOTCAST_DEMO_COMMAND_LINE_H_
#define KNOTCAST_DEMO_COMMAND_LINE_H_

#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "knotcast/status.h"

namespace knotcast::demo {

struct Args {
  std::vector<std::string> positional;
  std::map<std::string, std::string> options;
  std::set<std::string> flags;
};

// Parses argv into positionals, --key value options and flags; false on an
// unknown option or a missing value.
inline bool Parse(int argc, char** argv, int first, const std::set<std::string>& with_value,
           const std::set<std::string>& flag_names, Args* a, std::string* error) {
  for (int i = first; i < argc; ++i) {
    std::string s = argv[i];
    if (s == "-h" || s == "--help") {
      a->flags.insert("help");
    } else if (s.size() > 1 && s[0] == '-') {
      if (with_value.count(s)) {
        if (i + 1 >= argc) {
          *error = s + " needs a value";
          return false;
        }
        a->options[s] = argv[++i];
      } else if (flag_names.count(s)) {
        a->flags.insert(s);
      } else {
        *error = "unknown option " + s;
        return false;
      }
    } else {
      a->positional.push_back(s);
    }
  }
  return true;
}

// A plain decimal number ("8", "0.5", "-2") in [lo, hi]. strtod alone would
// also take hexadecimal, inf, exponents and leading blanks.
inline bool ToNumber(const std::string& s, double lo, double hi, double* v) {
  const size_t first = !s.empty() && s[0] == '-' ? 1 : 0;
  bool digit = false, point = false;
  for (size_t i = first; i < s.size(); ++i) {
    if (s[i] >= '0' && s[i] <= '9') digit = true;
    else if (s[i] == '.' && !point) point = true;
    else return false;
  }
  if (!digit) return false;
  char* end = nullptr;
  const double d = std::strtod(s.c_str(), &end);
  if (*end != '\0' || !(d >= lo && d <= hi)) return false;
  *v = d;
  return true;
}

inline int Fail(const std::string& msg) {
  std::fprintf(stderr, "knotcast: %s\n", msg.c_str());
  return 1;
}

inline int Fail(const Status& s) { return Fail(s.message()); }

// True when both paths name one existing file (writing would destroy the input).
inline bool SameFile(const std::string& a, const std::string& b) {
  struct stat sa, sb;
  return stat(a.c_str(), &sa) == 0 && stat(b.c_str(), &sb) == 0 && sa.st_dev == sb.st_dev && sa.st_ino == sb.st_ino;
}

// True when a file can be made at `path`: no directory is there, and the
// directory it would go in exists and takes new files. For outputs written
// after the work, checked before it.
inline bool CanCreate(const std::string& path) {
  struct stat st;
  if (stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode)) return false;
  const size_t slash = path.find_last_of('/');
  const std::string dir = slash == std::string::npos ? "." : slash == 0 ? "/" : path.substr(0, slash);
  return stat(dir.c_str(), &st) == 0 && S_ISDIR(st.st_mode) && access(dir.c_str(), W_OK | X_OK) == 0;
}

// Reads option `name` into *out when given; false (with *err set) when it is
// not a number in [lo, hi], or for an integer *out not a whole one.
template <typename T>
inline bool NumberOption(const Args& a, const char* name, double lo, double hi, T* out, std::string* err) {
  const auto it = a.options.find(name);
  if (it == a.options.end()) return true;
  constexpr bool whole = std::is_integral_v<T>;
  double v;
  if (!ToNumber(it->second, lo, hi, &v) || (whole && v != std::floor(v))) {
    char range[96];
    std::snprintf(range, sizeof range, "%s must be a %s %g..%g", name, whole ? "whole number" : "number", lo, hi);
    *err = range;
    return false;
  }
  *out = static_cast<T>(v);
  return true;
}

// Reads option `name` into *out when given (and sets *given); false (with
// *err set) when it is none of the two `choices`.
template <typename T>
inline bool ChoiceOption(const Args& a, const char* name, const std::pair<const char*, T> (&choices)[2], T* out,
                  std::string* err, bool* given = nullptr) {
  const auto it = a.options.find(name);
  if (it == a.options.end()) return true;
  for (const auto& [word, value] : choices)
    if (it->second == word) {
      *out = value;
      if (given) *given = true;
      return true;
    }
  *err = std::string(name) + " must be " + choices[0].first + " or " + choices[1].first;
  return false;
}

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_COMMAND_LINE_H_
