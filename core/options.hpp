#pragma once
// Settings described once, next to the struct that holds them. A settings struct
// names each member with its key, a one-line doc and its range or names; the
// default is the member's initializer:
//
//   template <class V> void visitFields(V& v) {
//     v.field("buffers", buffers, "MMAP buffers (at least 4)", Range{2, 32});
//     v.field("pacing", pacing, "...", {{"realtime", Pacing::RealTime}, {"step", Pacing::Step}});
//   }
//
// OptionList is the visitor: it turns those calls into type-erased Options bound to
// one instance, which a schema (daemon/config.cpp) reads, checks, prints and lists.
// Dependency-free on purpose: core knows nothing of TOML.
#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <variant>
#include <vector>

namespace carmd {

// Inclusive bounds of a number (for a list of numbers: of each).
struct Range {
  double min = -1e300;
  double max = 1e300;
};

// One spelling of an enum value; several may name the same value (the first is printed).
template <class E>
struct Choice {
  std::string_view name;
  E value;
};

enum class OptionKind {
  Bool,
  Integer,     // value: int64, within range
  Number,      // value: double, within range
  Text,        // value: string, free
  Choice,      // value: string, one of choices
  ChoiceList,  // value: non-empty strings, each one of choices
  Numbers,     // value: exactly `count` doubles, each within range
};

using OptionValue = std::variant<bool, std::int64_t, double, std::string, std::vector<double>, std::vector<std::string>>;

struct Option {
  std::string section;  // e.g. "input.v4l2"
  std::string name;     // e.g. "buffers"
  std::string doc;
  OptionKind kind = OptionKind::Bool;
  Range range;
  std::vector<std::string> choices;
  std::size_t count = 0;  // Numbers
  std::function<OptionValue()> get;
  std::function<void(const OptionValue&)> set;  // a value of the kind's type, already checked

  std::string key() const { return section.empty() ? name : section + "." + name; }
};

struct OptionSection {
  std::string name;
  std::string doc;
};

class OptionList {
 public:
  // The fields named after this belong to section `name`, documented by `doc`.
  OptionList& section(std::string name, std::string doc = {}) {
    current_ = name;
    sections_.push_back({std::move(name), std::move(doc)});
    return *this;
  }
  // Every field the structs describe, in order, into the current section.
  template <class... S>
  OptionList& fields(S&... s) {
    (s.visitFields(*this), ...);
    return *this;
  }

  void field(std::string_view name, bool& m, std::string_view doc) {
    add(name, doc, OptionKind::Bool, {}, [&m] { return OptionValue(m); },
        [&m](const OptionValue& v) { m = std::get<bool>(v); });
  }
  template <class I>
    requires(std::is_integral_v<I> && !std::is_same_v<I, bool>)
  void field(std::string_view name, I& m, std::string_view doc, Range range) {
    add(name, doc, OptionKind::Integer, range, [&m] { return OptionValue(static_cast<std::int64_t>(m)); },
        [&m](const OptionValue& v) { m = static_cast<I>(std::get<std::int64_t>(v)); });
  }
  void field(std::string_view name, double& m, std::string_view doc, Range range) {
    add(name, doc, OptionKind::Number, range, [&m] { return OptionValue(m); },
        [&m](const OptionValue& v) { m = std::get<double>(v); });
  }
  void field(std::string_view name, std::string& m, std::string_view doc) {
    add(name, doc, OptionKind::Text, {}, [&m] { return OptionValue(m); },
        [&m](const OptionValue& v) { m = std::get<std::string>(v); });
  }
  template <class E, std::size_t N>
    requires std::is_enum_v<E>
  void field(std::string_view name, E& m, std::string_view doc, const Choice<std::type_identity_t<E>> (&names)[N]) {
    const std::vector<Choice<E>> table(std::begin(names), std::end(names));
    Option& o = add(
        name, doc, OptionKind::Choice, {}, [&m, table] { return OptionValue(std::string(nameOf(table, m))); },
        [&m, table](const OptionValue& v) { m = valueOf(table, std::get<std::string>(v)); });
    for (const auto& c : table) o.choices.emplace_back(c.name);
  }
  template <class E, std::size_t N>
    requires std::is_enum_v<E>
  void field(std::string_view name, std::vector<E>& m, std::string_view doc,
             const Choice<std::type_identity_t<E>> (&names)[N]) {
    const std::vector<Choice<E>> table(std::begin(names), std::end(names));
    Option& o = add(
        name, doc, OptionKind::ChoiceList, {},
        [&m, table] {
          std::vector<std::string> out;
          for (E e : m) out.emplace_back(nameOf(table, e));
          return OptionValue(out);
        },
        [&m, table](const OptionValue& v) {
          m.clear();
          for (const std::string& s : std::get<std::vector<std::string>>(v)) m.push_back(valueOf(table, s));
        });
    for (const auto& c : table) o.choices.emplace_back(c.name);
  }
  // Numbers kept in separate members (or an Eigen vector's coefficients), as one list.
  template <std::size_t N>
  void field(std::string_view name, std::array<double*, N> members, std::string_view doc, Range range) {
    Option& o = add(
        name, doc, OptionKind::Numbers, range,
        [members] {
          std::vector<double> out;
          for (const double* p : members) out.push_back(*p);
          return OptionValue(out);
        },
        [members](const OptionValue& v) {
          const auto& in = std::get<std::vector<double>>(v);
          for (std::size_t i = 0; i < N; ++i) *members[i] = in[i];
        });
    o.count = N;
  }

  const std::vector<Option>& options() const { return options_; }
  const std::vector<OptionSection>& sections() const { return sections_; }

 private:
  template <class E>
  static std::string_view nameOf(const std::vector<Choice<E>>& table, E e) {
    for (const auto& c : table)
      if (c.value == e) return c.name;
    return "?";
  }
  template <class E>
  static E valueOf(const std::vector<Choice<E>>& table, const std::string& s) {
    for (const auto& c : table)
      if (c.name == s) return c.value;
    return table.front().value;  // unreachable for a checked value
  }
  Option& add(std::string_view name, std::string_view doc, OptionKind kind, Range range,
              std::function<OptionValue()> get, std::function<void(const OptionValue&)> set) {
    Option o;
    o.section = current_;
    o.name = std::string(name);
    o.doc = std::string(doc);
    o.kind = kind;
    o.range = range;
    o.get = std::move(get);
    o.set = std::move(set);
    options_.push_back(std::move(o));
    return options_.back();
  }

  std::string current_;
  std::vector<OptionSection> sections_;
  std::vector<Option> options_;
};

}  // namespace carmd
