// Test harness for the generated C++ protocol header, driven by tests/test_protocol_native.py.
//
// Field dumps are `path=value` items separated by spaces, in wire order, e.g. `nodes[0].motor[1].duty=-42`.
// Integers (and enums, flags, bools) are decimal; floats are their IEEE-754 bits as `f:3f800000`; text is
// the hex of its whole fixed-size array.
//
// Modes (one request per stdin line, one answer per stdout line):
//   decode    <frame hex>               -> "FRAME <type> <src> <dst> <seq> <re-encoded frame hex> <dump>" or "NONE"
//   encode    <type> <src> <dst> <seq> <dump>   -> "<frame hex>" (fields set from the dump)
//   cobs      <hex>                     -> "<cobs-encoded hex>"
//   crc       <hex>                     -> "<crc as 4 hex digits>"
//   random N SEED (argv)                -> N lines "<frame hex> <dump>" of random valid messages
//   stream (binary stdin)               -> one "<frame hex>" line per decoded frame, then "COUNTERS k=v ..."
#include <cinttypes>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "panovine_protocol.h"

using namespace panovine::proto;

namespace {

std::string to_hex(const uint8_t* data, size_t n) {
  static const char* digits = "0123456789abcdef";
  std::string s;
  for (size_t i = 0; i < n; ++i) {
    s += digits[data[i] >> 4];
    s += digits[data[i] & 15];
  }
  return s;
}

std::vector<uint8_t> from_hex(const std::string& hex) {
  std::vector<uint8_t> out;
  for (size_t i = 0; i + 1 < hex.size(); i += 2) out.push_back(static_cast<uint8_t>(std::stoul(hex.substr(i, 2), nullptr, 16)));
  return out;
}

// Keeps the dotted/indexed path of the field being visited.
class PathTracker {
 public:
  void enter(const char* name, int index) {
    marks_.push_back(path_.size());
    if (!path_.empty()) path_ += '.';
    path_ += name;
    if (index >= 0) path_ += "[" + std::to_string(index) + "]";
  }
  void leave() {
    path_.resize(marks_.back());
    marks_.pop_back();
  }
  std::string child(const char* name) const { return path_.empty() ? name : path_ + "." + name; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::vector<size_t> marks_;
};

class Dumper : public PathTracker {
 public:
  std::string out;
  template <class T>
  void number(T& v, double, double) {
    if constexpr (std::is_floating_point<T>::value) {
      uint32_t bits;
      memcpy(&bits, &v, 4);
      char buf[16];
      snprintf(buf, sizeof buf, "f:%08" PRIx32, bits);
      emit(path(), buf);
    } else {
      emit(path(), std::to_string(static_cast<long long>(v)));
    }
  }
  template <class T, size_t N>
  void one_of(T& v, const T (&)[N]) { number(v, 0, 0); }
  void boolean(bool& v) { emit(path(), v ? "1" : "0"); }
  template <class E>
  void enumeration(E& v) { emit(path(), std::to_string(static_cast<long long>(v))); }
  template <class T>
  void flags(T& v, T) { emit(path(), std::to_string(static_cast<long long>(v))); }
  void text(const char* name, char* s, size_t n) { emit(child(name), to_hex(reinterpret_cast<uint8_t*>(s), n)); }

 private:
  void emit(const std::string& p, const std::string& value) {
    if (!out.empty()) out += ' ';
    out += p + "=" + value;
  }
};

class Setter : public PathTracker {
 public:
  explicit Setter(std::map<std::string, std::string> values) : values_(std::move(values)) {}
  template <class T>
  void number(T& v, double, double) {
    const std::string& s = at(path());
    if constexpr (std::is_floating_point<T>::value) {
      uint32_t bits = static_cast<uint32_t>(std::stoul(s.substr(2), nullptr, 16));
      memcpy(&v, &bits, 4);
    } else {
      v = static_cast<T>(std::stoll(s));
    }
  }
  template <class T, size_t N>
  void one_of(T& v, const T (&)[N]) { number(v, 0, 0); }
  void boolean(bool& v) { v = at(path()) == "1"; }
  template <class E>
  void enumeration(E& v) { v = static_cast<E>(std::stoll(at(path()))); }
  template <class T>
  void flags(T& v, T) { v = static_cast<T>(std::stoll(at(path()))); }
  void text(const char* name, char* s, size_t n) {
    std::vector<uint8_t> bytes = from_hex(at(child(name)));
    memset(s, 0, n);
    memcpy(s, bytes.data(), bytes.size() < n ? bytes.size() : n);
  }

 private:
  const std::string& at(const std::string& p) {
    auto it = values_.find(p);
    if (it == values_.end()) {
      std::cerr << "missing field " << p << "\n";
      std::exit(3);
    }
    return it->second;
  }
  std::map<std::string, std::string> values_;
};

class Randomizer : public PathTracker {
 public:
  explicit Randomizer(std::mt19937_64& rng) : rng_(rng) {}
  template <class T>
  void number(T& v, double lo, double hi) {
    if constexpr (std::is_floating_point<T>::value) {
      v = static_cast<T>(std::uniform_real_distribution<double>(lo, hi)(rng_));
    } else {
      v = static_cast<T>(std::uniform_int_distribution<long long>(static_cast<long long>(lo), static_cast<long long>(hi))(rng_));
    }
  }
  template <class T, size_t N>
  void one_of(T& v, const T (&values)[N]) { v = values[rng_() % N]; }
  void boolean(bool& v) { v = rng_() & 1; }
  template <class E>
  void enumeration(E& v) { v = EnumInfo<E>::kValues[rng_() % EnumInfo<E>::kCount]; }
  template <class T>
  void flags(T& v, T mask) { v = static_cast<T>(rng_() & mask); }
  void text(const char*, char* s, size_t n) {
    memset(s, 0, n);
    const size_t len = rng_() % (n + 1);
    for (size_t i = 0; i < len; ++i) s[i] = static_cast<char>(' ' + rng_() % 95);
  }

 private:
  std::mt19937_64& rng_;
};

std::map<std::string, std::string> parse_dump(std::istream& in) {
  std::map<std::string, std::string> values;
  std::string item;
  while (in >> item) {
    const size_t eq = item.find('=');
    values[item.substr(0, eq)] = item.substr(eq + 1);
  }
  return values;
}

template <class M>
std::string frame_hex(const M& msg, uint8_t src, uint8_t dst, uint8_t seq) {
  uint8_t buf[kMaxFrameSize];
  const size_t n = encode_message(msg, src, dst, seq, buf, sizeof buf);
  return to_hex(buf, n);
}

std::string counters_line(const FrameDecoder& d) {
  const auto& c = d.counters();
  std::ostringstream s;
  s << "COUNTERS frames_ok=" << c.frames_ok << " crc_errors=" << c.crc_errors << " framing_errors=" << c.framing_errors
    << " overruns=" << c.overruns << " unknown_types=" << c.unknown_types << " version_mismatches=" << c.version_mismatches << " broadcast_sources=" << c.broadcast_sources;
  return s.str();
}

int mode_decode() {
  std::string line;
  while (std::getline(std::cin, line)) {
    std::vector<uint8_t> bytes = from_hex(line);
    FrameDecoder d;
    std::string answer = "NONE";
    for (uint8_t b : bytes) {
      if (!d.push(b)) continue;
      const Header h = d.header();
      with_message_type(h.type, [&](auto& msg) {
        d.decode(msg);
        Dumper dump;
        visit(msg, dump);
        answer = "FRAME " + std::to_string(h.type) + " " + std::to_string(h.source) + " " + std::to_string(h.destination) + " " +
                 std::to_string(h.sequence) + " " + frame_hex(msg, h.source, h.destination, h.sequence) + " " + dump.out;
      });
    }
    std::cout << answer << "\n" << std::flush;
  }
  return 0;
}

int mode_encode() {
  std::string line;
  while (std::getline(std::cin, line)) {
    std::istringstream in(line);
    unsigned type, src, dst, seq;
    in >> type >> src >> dst >> seq;
    Setter set(parse_dump(in));
    std::string answer = "UNKNOWN";
    with_message_type(static_cast<uint8_t>(type), [&](auto& msg) {
      visit(msg, set);
      answer = frame_hex(msg, static_cast<uint8_t>(src), static_cast<uint8_t>(dst), static_cast<uint8_t>(seq));
    });
    std::cout << answer << "\n" << std::flush;
  }
  return 0;
}

int mode_bytes(bool crc) {
  std::string line;
  while (std::getline(std::cin, line)) {
    std::vector<uint8_t> bytes = from_hex(line);
    if (crc) {
      char buf[8];
      snprintf(buf, sizeof buf, "%04x", crc16(bytes.data(), bytes.size()));
      std::cout << buf << "\n";
    } else {
      std::vector<uint8_t> out(bytes.size() + bytes.size() / 254 + 1);
      const size_t n = cobs_encode(bytes.data(), bytes.size(), out.data(), out.size());
      std::cout << to_hex(out.data(), n) << "\n";
    }
    std::cout << std::flush;
  }
  return 0;
}

int mode_random(long count, unsigned long long seed) {
  std::mt19937_64 rng(seed);
  std::vector<uint8_t> types;
  for (unsigned t = 0; t < 256; ++t) {
    size_t size;
    if (payload_size(static_cast<uint8_t>(t), size)) types.push_back(static_cast<uint8_t>(t));
  }
  for (long i = 0; i < count; ++i) {
    const uint8_t type = types[rng() % types.size()];
    with_message_type(type, [&](auto& msg) {
      Randomizer fill(rng);
      visit(msg, fill);
      if (!valid(msg)) {
        std::cerr << "randomizer produced an invalid " << message_name(type) << "\n";
        std::exit(4);
      }
      Dumper dump;
      visit(msg, dump);
      const uint8_t src = static_cast<uint8_t>(rng() % 0xFF);  // any address but broadcast
      std::cout << frame_hex(msg, src, static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng())) << " " << dump.out << "\n";
    });
  }
  return 0;
}

int mode_stream() {
  FrameDecoder d;
  int c;
  while ((c = std::getchar()) != EOF) {
    if (!d.push(static_cast<uint8_t>(c))) continue;
    const Header h = d.header();
    with_message_type(h.type, [&](auto& msg) {
      d.decode(msg);
      std::cout << frame_hex(msg, h.source, h.destination, h.sequence) << "\n";
    });
  }
  std::cout << counters_line(d) << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const std::string mode = argc > 1 ? argv[1] : "";
  if (mode == "decode") return mode_decode();
  if (mode == "encode") return mode_encode();
  if (mode == "cobs") return mode_bytes(false);
  if (mode == "crc") return mode_bytes(true);
  if (mode == "random" && argc == 4) return mode_random(std::stol(argv[2]), std::stoull(argv[3]));
  if (mode == "stream") return mode_stream();
  std::cerr << "usage: protocol_harness decode|encode|cobs|crc|stream|random N SEED\n";
  return 2;
}
