// A minimal unit-test harness that builds with any C++17 compiler (CMake here, PlatformIO's custom test
// framework with test_custom_runner.py): TEST(name) { CHECK(...); }, then main() { return unit::run_all(); }.
// Output, one line per test: "PASS name" or "FAIL name: file:line: what".
#pragma once

#include <stdio.h>

#include <string>
#include <type_traits>
#include <vector>

namespace unit {

struct Case {
  const char* name;
  void (*fn)();
};

inline std::vector<Case>& registry() {
  static std::vector<Case> cases;
  return cases;
}

inline std::string& failure() {
  static std::string message;
  return message;
}

struct Registrar {
  Registrar(const char* name, void (*fn)()) { registry().push_back({name, fn}); }
};

template <class T>
std::string show(const T& v) {
  if constexpr (std::is_enum_v<T>) {
    return std::to_string(static_cast<long long>(v));
  } else if constexpr (std::is_floating_point_v<T>) {
    return std::to_string(static_cast<double>(v));
  } else if constexpr (std::is_same_v<T, bool>) {
    return v ? "true" : "false";
  } else {
    return std::to_string(static_cast<long long>(v));
  }
}

inline void fail(const char* file, int line, const std::string& what) {
  if (failure().empty()) failure() = std::string(file) + ":" + std::to_string(line) + ": " + what;
}

inline int run_all() {
  int failed = 0;
  for (const Case& c : registry()) {
    failure().clear();
    c.fn();
    if (failure().empty()) {
      printf("PASS %s\n", c.name);
    } else {
      printf("FAIL %s: %s\n", c.name, failure().c_str());
      ++failed;
    }
  }
  printf("%d tests, %d failed\n", static_cast<int>(registry().size()), failed);
  return failed == 0 ? 0 : 1;
}

}  // namespace unit

#define TEST(name)                                                  \
  static void name();                                               \
  static const unit::Registrar name##_registrar(#name, &name);      \
  static void name()

#define CHECK(cond)                                     \
  do {                                                  \
    if (!(cond)) {                                      \
      unit::fail(__FILE__, __LINE__, "CHECK(" #cond ")"); \
      return;                                           \
    }                                                   \
  } while (0)

#define CHECK_EQ(a, b)                                                                                   \
  do {                                                                                                   \
    const auto va_ = (a);                                                                                \
    const auto vb_ = (b);                                                                                \
    if (!(va_ == vb_)) {                                                                                 \
      unit::fail(__FILE__, __LINE__, #a " == " #b " (" + unit::show(va_) + " vs " + unit::show(vb_) + ")"); \
      return;                                                                                            \
    }                                                                                                    \
  } while (0)

#define CHECK_NEAR(a, b, tol)                                                                              \
  do {                                                                                                     \
    const double va_ = static_cast<double>(a);                                                             \
    const double vb_ = static_cast<double>(b);                                                             \
    if (!(va_ - vb_ <= (tol) && vb_ - va_ <= (tol))) {                                                     \
      unit::fail(__FILE__, __LINE__, #a " ~ " #b " (" + unit::show(va_) + " vs " + unit::show(vb_) + ")"); \
      return;                                                                                              \
    }                                                                                                      \
  } while (0)
