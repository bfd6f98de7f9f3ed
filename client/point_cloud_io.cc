#include "client/point_cloud_io.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <optional>
#include <sstream>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace blindspot {
namespace {

// ------------------------------------------------------------ shared bits

absl::Status LineError(int64_t line, absl::string_view message) {
  return absl::InvalidArgumentError(absl::StrCat("line ", line, ": ", message));
}

// Whitespace-separated tokens of a line.
std::vector<absl::string_view> Tokens(absl::string_view line) {
  return absl::StrSplit(line, absl::ByAnyChar(" \t\r\v\f"), absl::SkipEmpty());
}

// Splits `text` into lines (without '\n' and a trailing '\r'), calling
// `fn(line_number, line)` until it returns a non-OK status.
template <typename Fn>
absl::Status ForEachLine(absl::string_view text, int64_t first_line, Fn fn) {
  int64_t line_number = first_line;
  while (!text.empty()) {
    const size_t end = text.find('\n');
    absl::string_view line = text.substr(0, end);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (absl::Status s = fn(line_number, line); !s.ok()) return s;
    if (end == absl::string_view::npos) break;
    text.remove_prefix(end + 1);
    ++line_number;
  }
  return absl::OkStatus();
}

// `value` as a coordinate: finite and within float range.
std::optional<std::string> CoordinateProblem(double value) {
  if (!std::isfinite(value)) return std::string("is not finite");
  if (std::fabs(value) > std::numeric_limits<float>::max()) {
    return std::string("does not fit a float");
  }
  return std::nullopt;
}

// -------------------------------------------------------------- PLY header

enum class PlyType {
  kInt8,
  kUint8,
  kInt16,
  kUint16,
  kInt32,
  kUint32,
  kFloat32,
  kFloat64
};

std::optional<PlyType> PlyTypeFromName(absl::string_view name) {
  static constexpr std::pair<const char*, PlyType> kNames[] = {
      {"char", PlyType::kInt8},      {"int8", PlyType::kInt8},
      {"uchar", PlyType::kUint8},    {"uint8", PlyType::kUint8},
      {"short", PlyType::kInt16},    {"int16", PlyType::kInt16},
      {"ushort", PlyType::kUint16},  {"uint16", PlyType::kUint16},
      {"int", PlyType::kInt32},      {"int32", PlyType::kInt32},
      {"uint", PlyType::kUint32},    {"uint32", PlyType::kUint32},
      {"float", PlyType::kFloat32},  {"float32", PlyType::kFloat32},
      {"double", PlyType::kFloat64}, {"float64", PlyType::kFloat64},
  };
  for (const auto& [n, type] : kNames) {
    if (name == n) return type;
  }
  return std::nullopt;
}

size_t PlyTypeSize(PlyType type) {
  switch (type) {
    case PlyType::kInt8:
    case PlyType::kUint8:
      return 1;
    case PlyType::kInt16:
    case PlyType::kUint16:
      return 2;
    case PlyType::kInt32:
    case PlyType::kUint32:
    case PlyType::kFloat32:
      return 4;
    case PlyType::kFloat64:
      return 8;
  }
  return 0;
}

bool IsFloatType(PlyType type) {
  return type == PlyType::kFloat32 || type == PlyType::kFloat64;
}

struct PlyProperty {
  std::string name;
  bool is_list = false;
  PlyType count_type = PlyType::kUint8;  // lists only
  PlyType type = PlyType::kFloat32;      // the value, or a list's items
  std::string type_name;                 // as written, for messages
};

struct PlyElement {
  std::string name;
  uint64_t count = 0;
  int64_t line = 0;  // of its "element" line
  std::vector<PlyProperty> properties;
};

enum class PlyFormat { kAscii, kBinaryLittleEndian };

struct PlyHeader {
  PlyFormat format = PlyFormat::kAscii;
  std::vector<PlyElement> elements;
  size_t body_offset = 0;      // first byte after "end_header\n"
  int64_t body_line = 0;       // line number of the first body line
  int vertex_element = -1;     // index into elements
  int x = -1, y = -1, z = -1;  // property indices in the vertex element
};

absl::StatusOr<PlyHeader> ParsePlyHeader(absl::string_view contents) {
  PlyHeader header;
  bool have_format = false;
  bool done = false;
  size_t pos = 0;
  int64_t line_number = 0;
  while (!done) {
    if (pos >= contents.size()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "PLY header has no end_header line (", line_number, " lines read)"));
    }
    const size_t end = contents.find('\n', pos);
    if (end == absl::string_view::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("PLY header has no end_header line (", line_number + 1,
                       " lines read)"));
    }
    absl::string_view line = contents.substr(pos, end - pos);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    pos = end + 1;
    ++line_number;
    if (line_number == 1) {
      if (line != "ply") {
        return LineError(1, "expected \"ply\" (not a PLY file)");
      }
      continue;
    }
    const std::vector<absl::string_view> tokens = Tokens(line);
    if (tokens.empty()) return LineError(line_number, "empty header line");
    const absl::string_view keyword = tokens[0];
    if (keyword == "comment" || keyword == "obj_info") continue;
    if (keyword == "format") {
      if (have_format) return LineError(line_number, "second format line");
      if (!header.elements.empty()) {
        return LineError(line_number, "format must come before any element");
      }
      if (tokens.size() != 3) {
        return LineError(line_number, "expected \"format TYPE 1.0\"");
      }
      if (tokens[1] == "ascii") {
        header.format = PlyFormat::kAscii;
      } else if (tokens[1] == "binary_little_endian") {
        header.format = PlyFormat::kBinaryLittleEndian;
      } else if (tokens[1] == "binary_big_endian") {
        return LineError(line_number,
                         "format binary_big_endian is not supported (ascii "
                         "and binary_little_endian are)");
      } else {
        return LineError(line_number,
                         absl::StrCat("unknown format \"", tokens[1], "\""));
      }
      if (tokens[2] != "1.0") {
        return LineError(line_number, absl::StrCat("unsupported version \"",
                                                   tokens[2], "\" (1.0 is)"));
      }
      have_format = true;
    } else if (keyword == "element") {
      if (!have_format) {
        return LineError(line_number, "element before the format line");
      }
      if (tokens.size() != 3) {
        return LineError(line_number, "expected \"element NAME COUNT\"");
      }
      PlyElement element;
      element.name = std::string(tokens[1]);
      element.line = line_number;
      if (!absl::SimpleAtoi(tokens[2], &element.count) ||
          tokens[2].front() == '-' || tokens[2].front() == '+') {
        return LineError(
            line_number,
            absl::StrCat("element ", element.name, ": count \"", tokens[2],
                         "\" is not a non-negative integer"));
      }
      for (const PlyElement& other : header.elements) {
        if (other.name == element.name) {
          return LineError(line_number, absl::StrCat("element ", element.name,
                                                     " declared twice"));
        }
      }
      header.elements.push_back(std::move(element));
    } else if (keyword == "property") {
      if (header.elements.empty()) {
        return LineError(line_number, "property before any element");
      }
      PlyElement& element = header.elements.back();
      PlyProperty property;
      if (tokens.size() >= 2 && tokens[1] == "list") {
        if (tokens.size() != 5) {
          return LineError(line_number,
                           "expected \"property list COUNT_TYPE TYPE NAME\"");
        }
        std::optional<PlyType> count_type = PlyTypeFromName(tokens[2]);
        std::optional<PlyType> item_type = PlyTypeFromName(tokens[3]);
        if (!count_type.has_value() || IsFloatType(*count_type)) {
          return LineError(line_number,
                           absl::StrCat("list count type \"", tokens[2],
                                        "\" is not an integer type"));
        }
        if (!item_type.has_value()) {
          return LineError(line_number, absl::StrCat("unknown property type \"",
                                                     tokens[3], "\""));
        }
        property.is_list = true;
        property.count_type = *count_type;
        property.type = *item_type;
        property.type_name = absl::StrCat("list ", tokens[2], " ", tokens[3]);
        property.name = std::string(tokens[4]);
      } else {
        if (tokens.size() != 3) {
          return LineError(line_number, "expected \"property TYPE NAME\"");
        }
        std::optional<PlyType> type = PlyTypeFromName(tokens[1]);
        if (!type.has_value()) {
          return LineError(line_number, absl::StrCat("unknown property type \"",
                                                     tokens[1], "\""));
        }
        property.type = *type;
        property.type_name = std::string(tokens[1]);
        property.name = std::string(tokens[2]);
      }
      for (const PlyProperty& other : element.properties) {
        if (other.name == property.name) {
          return LineError(
              line_number,
              absl::StrCat("element ", element.name, ": property '",
                           property.name, "' declared twice"));
        }
      }
      element.properties.push_back(std::move(property));
    } else if (keyword == "end_header") {
      if (tokens.size() != 1) {
        return LineError(line_number, "unexpected text after end_header");
      }
      done = true;
    } else {
      return LineError(line_number, absl::StrCat("unknown header keyword \"",
                                                 keyword, "\""));
    }
  }
  if (!have_format) {
    return absl::InvalidArgumentError("PLY header has no format line");
  }
  header.body_offset = pos;
  header.body_line = line_number + 1;

  for (size_t e = 0; e < header.elements.size(); ++e) {
    const PlyElement& element = header.elements[e];
    if (element.properties.empty()) {
      return LineError(element.line, absl::StrCat("element ", element.name,
                                                  " has no properties"));
    }
    if (element.name == "vertex") header.vertex_element = static_cast<int>(e);
  }
  if (header.vertex_element < 0) {
    return absl::InvalidArgumentError("PLY header has no vertex element");
  }
  const PlyElement& vertex = header.elements[header.vertex_element];
  for (auto [axis, index] : {std::pair<const char*, int*>{"x", &header.x},
                             {"y", &header.y},
                             {"z", &header.z}}) {
    for (size_t p = 0; p < vertex.properties.size(); ++p) {
      if (vertex.properties[p].name == axis) *index = static_cast<int>(p);
    }
    if (*index < 0) {
      return LineError(
          vertex.line,
          absl::StrCat("element vertex has no property '", axis, "'"));
    }
    const PlyProperty& property = vertex.properties[*index];
    if (property.is_list || !IsFloatType(property.type)) {
      return LineError(vertex.line, absl::StrCat("vertex property '", axis,
                                                 "' is ", property.type_name,
                                                 "; expected float or double"));
    }
  }
  return header;
}

// Which output coordinate (0, 1, 2) property `p` of element `e` is, or -1.
int AxisOf(const PlyHeader& header, size_t e, size_t p) {
  if (static_cast<int>(e) != header.vertex_element) return -1;
  const int index = static_cast<int>(p);
  if (index == header.x) return 0;
  if (index == header.y) return 1;
  if (index == header.z) return 2;
  return -1;
}

// ---------------------------------------------------------------- PLY ascii

// Parses an ascii token as `type`; false when it is not one.
bool ParseAsciiValue(absl::string_view token, PlyType type, double* value) {
  if (IsFloatType(type)) return absl::SimpleAtod(token, value);
  int64_t integer = 0;
  if (!absl::SimpleAtoi(token, &integer)) return false;
  int64_t lo = 0, hi = 0;
  switch (type) {
    case PlyType::kInt8:
      lo = INT8_MIN;
      hi = INT8_MAX;
      break;
    case PlyType::kUint8:
      lo = 0;
      hi = UINT8_MAX;
      break;
    case PlyType::kInt16:
      lo = INT16_MIN;
      hi = INT16_MAX;
      break;
    case PlyType::kUint16:
      lo = 0;
      hi = UINT16_MAX;
      break;
    case PlyType::kInt32:
      lo = INT32_MIN;
      hi = INT32_MAX;
      break;
    case PlyType::kUint32:
      lo = 0;
      hi = UINT32_MAX;
      break;
    default:
      return false;
  }
  if (integer < lo || integer > hi) return false;
  *value = static_cast<double>(integer);
  return true;
}

absl::Status ParsePlyAscii(const PlyHeader& header, absl::string_view body,
                           std::vector<float>* points) {
  size_t element_index = 0;
  uint64_t instance = 0;
  // Skip elements with no instances.
  auto advance_to_next_instance = [&] {
    while (element_index < header.elements.size() &&
           instance >= header.elements[element_index].count) {
      ++element_index;
      instance = 0;
    }
  };
  advance_to_next_instance();
  int64_t last_line = header.body_line - 1;
  absl::Status status = ForEachLine(
      body, header.body_line,
      [&](int64_t line_number, absl::string_view line) -> absl::Status {
        last_line = line_number;
        const std::vector<absl::string_view> tokens = Tokens(line);
        if (element_index >= header.elements.size()) {
          if (tokens.empty()) return absl::OkStatus();
          return LineError(line_number, "data after the last element");
        }
        const PlyElement& element = header.elements[element_index];
        const std::string where =
            absl::StrCat(element.name, "[", instance, "]");
        if (tokens.empty()) {
          return LineError(line_number, absl::StrCat("blank line where ", where,
                                                     " was expected"));
        }
        size_t t = 0;
        float xyz[3] = {0, 0, 0};
        for (size_t p = 0; p < element.properties.size(); ++p) {
          const PlyProperty& property = element.properties[p];
          auto missing = [&] {
            return LineError(line_number,
                             absl::StrCat(where, " ends before property '",
                                          property.name, "'"));
          };
          uint64_t n = 1;
          if (property.is_list) {
            if (t >= tokens.size()) return missing();
            double count = 0;
            if (!ParseAsciiValue(tokens[t], property.count_type, &count)) {
              return LineError(
                  line_number,
                  absl::StrCat(where, ": list count of property '",
                               property.name, "' \"", tokens[t],
                               "\" is not a valid ", property.type_name));
            }
            if (count < 0) {
              return LineError(line_number,
                               absl::StrCat(where, ": list count of property '",
                                            property.name, "' is negative"));
            }
            n = static_cast<uint64_t>(count);
            ++t;
          }
          if (n > tokens.size() - t) return missing();
          for (uint64_t k = 0; k < n; ++k, ++t) {
            double value = 0;
            if (!ParseAsciiValue(tokens[t], property.type, &value)) {
              return LineError(
                  line_number,
                  absl::StrCat(where, ": property '", property.name,
                               "' value \"", tokens[t], "\" is not a valid ",
                               property.type_name));
            }
            const int axis = AxisOf(header, element_index, p);
            if (axis >= 0) {
              if (std::optional<std::string> problem = CoordinateProblem(value);
                  problem.has_value()) {
                return LineError(
                    line_number,
                    absl::StrCat(where, ": ", property.name, " ", *problem));
              }
              xyz[axis] = static_cast<float>(value);
            }
          }
        }
        if (t != tokens.size()) {
          return LineError(line_number,
                           absl::StrCat(where, " has ", tokens.size(),
                                        " values, its properties take ", t));
        }
        if (static_cast<int>(element_index) == header.vertex_element) {
          points->insert(points->end(), xyz, xyz + 3);
        }
        ++instance;
        advance_to_next_instance();
        return absl::OkStatus();
      });
  if (!status.ok()) return status;
  if (element_index < header.elements.size()) {
    return LineError(
        last_line + 1,
        absl::StrCat("data ends before ", header.elements[element_index].name,
                     "[", instance, "] (the header declares ",
                     header.elements[element_index].count, ")"));
  }
  return absl::OkStatus();
}

// --------------------------------------------------------------- PLY binary

uint64_t LoadLittleEndian(const char* p, size_t size) {
  uint64_t bits = 0;
  for (size_t i = 0; i < size; ++i) {
    bits |= static_cast<uint64_t>(static_cast<unsigned char>(p[i])) << (8 * i);
  }
  return bits;
}

// The value of a binary scalar of `type` at `p`.
double LoadBinaryValue(const char* p, PlyType type) {
  const uint64_t bits = LoadLittleEndian(p, PlyTypeSize(type));
  switch (type) {
    case PlyType::kInt8:
      return static_cast<int8_t>(bits);
    case PlyType::kUint8:
      return static_cast<uint8_t>(bits);
    case PlyType::kInt16:
      return static_cast<int16_t>(bits);
    case PlyType::kUint16:
      return static_cast<uint16_t>(bits);
    case PlyType::kInt32:
      return static_cast<int32_t>(bits);
    case PlyType::kUint32:
      return static_cast<uint32_t>(bits);
    case PlyType::kFloat32: {
      const uint32_t b32 = static_cast<uint32_t>(bits);
      float f;
      std::memcpy(&f, &b32, sizeof(f));
      return f;
    }
    case PlyType::kFloat64: {
      double d;
      std::memcpy(&d, &bits, sizeof(d));
      return d;
    }
  }
  return 0;
}

absl::Status ParsePlyBinary(const PlyHeader& header, absl::string_view body,
                            std::vector<float>* points) {
  const char* const data = body.data();
  const size_t size = body.size();
  size_t pos = 0;
  for (size_t e = 0; e < header.elements.size(); ++e) {
    const PlyElement& element = header.elements[e];
    const bool is_vertex = static_cast<int>(e) == header.vertex_element;
    bool fixed_size = true;
    size_t instance_bytes = 0;
    for (const PlyProperty& property : element.properties) {
      if (property.is_list) fixed_size = false;
      instance_bytes += PlyTypeSize(property.type);
    }
    if (fixed_size && !is_vertex) {
      // Skip the whole element at once.
      if (element.count > (size - pos) / instance_bytes) {
        const uint64_t complete = (size - pos) / instance_bytes;
        return absl::InvalidArgumentError(absl::StrCat(
            "binary data ends inside ", element.name, "[", complete,
            "] (the header declares ", element.count, ")"));
      }
      pos += element.count * instance_bytes;
      continue;
    }
    for (uint64_t i = 0; i < element.count; ++i) {
      float xyz[3] = {0, 0, 0};
      for (size_t p = 0; p < element.properties.size(); ++p) {
        const PlyProperty& property = element.properties[p];
        auto truncated = [&] {
          return absl::InvalidArgumentError(
              absl::StrCat("binary data ends inside ", element.name, "[", i,
                           "], property '", property.name, "' (byte ", pos,
                           " of ", size, " after the header)"));
        };
        uint64_t n = 1;
        if (property.is_list) {
          const size_t count_size = PlyTypeSize(property.count_type);
          if (size - pos < count_size) return truncated();
          const double count = LoadBinaryValue(data + pos, property.count_type);
          if (count < 0) {
            return absl::InvalidArgumentError(absl::StrCat(
                element.name, "[", i, "]: list count of property '",
                property.name, "' is negative"));
          }
          pos += count_size;
          n = static_cast<uint64_t>(count);
        }
        const size_t item_size = PlyTypeSize(property.type);
        if (n > (size - pos) / item_size) return truncated();
        const int axis = AxisOf(header, e, p);
        if (axis >= 0) {
          const double value = LoadBinaryValue(data + pos, property.type);
          if (std::optional<std::string> problem = CoordinateProblem(value);
              problem.has_value()) {
            return absl::InvalidArgumentError(absl::StrCat(
                element.name, "[", i, "]: ", property.name, " ", *problem));
          }
          xyz[axis] = static_cast<float>(value);
        }
        pos += n * item_size;
      }
      if (is_vertex) points->insert(points->end(), xyz, xyz + 3);
    }
  }
  if (pos != size) {
    return absl::InvalidArgumentError(absl::StrCat(
        size - pos, " bytes after the last element (", size,
        " bytes of binary data, the header's elements take ", pos, ")"));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::vector<float>> ParsePlyPoints(absl::string_view contents) {
  absl::StatusOr<PlyHeader> header = ParsePlyHeader(contents);
  if (!header.ok()) return header.status();
  const uint64_t vertices = header->elements[header->vertex_element].count;
  std::vector<float> points;
  // Every vertex takes at least one byte: bound the reservation by the
  // input so a lying header cannot make us allocate.
  points.reserve(3 * std::min<uint64_t>(vertices, contents.size()));
  const absl::string_view body = contents.substr(header->body_offset);
  absl::Status status = header->format == PlyFormat::kAscii
                            ? ParsePlyAscii(*header, body, &points)
                            : ParsePlyBinary(*header, body, &points);
  if (!status.ok()) return status;
  return points;
}

absl::StatusOr<std::vector<float>> ParseXyzPoints(absl::string_view contents) {
  std::vector<float> points;
  absl::Status status = ForEachLine(
      contents, 1,
      [&](int64_t line_number, absl::string_view line) -> absl::Status {
        const size_t hash = line.find('#');
        if (hash != absl::string_view::npos) line = line.substr(0, hash);
        const std::vector<absl::string_view> tokens = Tokens(line);
        if (tokens.empty()) return absl::OkStatus();
        if (tokens.size() < 3) {
          return LineError(
              line_number,
              absl::StrCat("expected \"x y z\", got ", tokens.size(), " value",
                           tokens.size() == 1 ? "" : "s"));
        }
        static constexpr const char* kAxis[] = {"x", "y", "z"};
        float xyz[3];
        for (int i = 0; i < 3; ++i) {
          double value = 0;
          if (!absl::SimpleAtod(tokens[i], &value)) {
            return LineError(
                line_number,
                absl::StrCat(kAxis[i], " \"", tokens[i], "\" is not a number"));
          }
          if (std::optional<std::string> problem = CoordinateProblem(value);
              problem.has_value()) {
            return LineError(line_number,
                             absl::StrCat(kAxis[i], " ", *problem));
          }
          xyz[i] = static_cast<float>(value);
        }
        points.insert(points.end(), xyz, xyz + 3);
        return absl::OkStatus();
      });
  if (!status.ok()) return status;
  return points;
}

absl::StatusOr<std::vector<float>> ReadPointCloudFile(const std::string& path) {
  const size_t dot = path.find_last_of('.');
  const size_t slash = path.find_last_of('/');
  std::string extension;
  if (dot != std::string::npos && (slash == std::string::npos || dot > slash)) {
    extension = absl::AsciiStrToLower(path.substr(dot + 1));
  }
  if (extension != "ply" && extension != "xyz") {
    return absl::InvalidArgumentError(absl::StrCat(
        path, ": unknown point cloud extension (expected .ply or .xyz)"));
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    return absl::NotFoundError(absl::StrCat(path, ": cannot open the file"));
  }
  std::ostringstream bytes;
  bytes << in.rdbuf();
  if (in.bad()) {
    return absl::DataLossError(absl::StrCat(path, ": read error"));
  }
  const std::string contents = bytes.str();
  absl::StatusOr<std::vector<float>> points =
      extension == "ply" ? ParsePlyPoints(contents) : ParseXyzPoints(contents);
  if (!points.ok()) {
    return absl::Status(points.status().code(),
                        absl::StrCat(path, ": ", points.status().message()));
  }
  return points;
}

}  // namespace blindspot
