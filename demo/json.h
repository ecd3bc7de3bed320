// A small JSON object writer for --stats and --json output.
#ifndef KNOTCAST_DEMO_JSON_H_
#define KNOTCAST_DEMO_JSON_H_

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

namespace knotcast::demo {

class JsonObject {
 public:
  JsonObject& Add(const std::string& key, double v) {
    char buf[64];
    if (!std::isfinite(v)) std::snprintf(buf, sizeof buf, "null");
    else if (v == std::floor(v) && std::abs(v) < 1e15) std::snprintf(buf, sizeof buf, "%.0f", v);
    else std::snprintf(buf, sizeof buf, "%.6g", v);
    return Raw(key, buf);
  }
  JsonObject& Add(const std::string& key, const std::string& v) { return Raw(key, Quote(v)); }
  JsonObject& Add(const std::string& key, const char* v) { return Raw(key, Quote(v)); }
  JsonObject& Add(const std::string& key, const JsonObject& v) { return Raw(key, v.str()); }
  JsonObject& Add(const std::string& key, const std::vector<JsonObject>& v) {
    std::string s = "[";
    for (size_t i = 0; i < v.size(); ++i) s += (i ? ",\n  " : "\n  ") + v[i].str();
    return Raw(key, s + (v.empty() ? "]" : "\n]"));
  }
  std::string str() const { return "{" + body_ + "}"; }

  static std::string Quote(const std::string& s) {
    std::string o = "\"";
    for (char c : s) {
      if (c == '"' || c == '\\') o += '\\', o += c;
      else if (static_cast<unsigned char>(c) < 0x20) {
        char b[8];
        std::snprintf(b, sizeof b, "\\u%04x", c);
        o += b;
      } else o += c;
    }
    return o + "\"";
  }

 private:
  JsonObject& Raw(const std::string& key, const std::string& value) {
    if (!body_.empty()) body_ += ", ";
    body_ += Quote(key) + ": " + value;
    return *this;
  }
  std::string body_;
};

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_JSON_H_
