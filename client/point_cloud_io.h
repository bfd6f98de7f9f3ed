// Readers of point cloud files for UpdateMap (blindspot.v1.PointCloud): PLY
// (format ascii or binary_little_endian) and plain xyz text. Both return
// the points packed x0, y0, z0, x1, ... as floats, in file order, ready for
// PointCloud::points_xyz_m; no frame conversion is applied.
//
// PLY: the `vertex` element must have scalar x, y and z properties of type
// float/float32 or double/float64. Its other properties (any type, lists
// too) and every other element (face, edge, ...) are read and skipped. An
// ascii body holds one element instance per line, in header order; blank
// lines are allowed only after the last one. A binary body must end
// exactly after the last element. binary_big_endian is refused.
//
// xyz: one point per line, "x y z" separated by spaces or tabs; further
// columns are ignored; '#' starts a comment up to the end of the line;
// blank and comment-only lines are skipped.
//
// Coordinates must be finite and fit a float. Errors are INVALID_ARGUMENT
// naming the line (1-based) or, for binary data, the element instance
// (0-based, e.g. "vertex[7]") and the property. An empty cloud (no
// vertices, no lines) is not an error here: the server refuses it.
//
// Usage:
//   absl::StatusOr<std::vector<float>> points =
//       ReadPointCloudFile("scan.ply");
//   if (!points.ok()) return points.status();
//   *request.mutable_point_cloud()->mutable_points_xyz_m() =
//       {points->begin(), points->end()};
//
// Cost: one pass over the bytes; memory for the result only (ReadPointCloud-
// File also holds the file's bytes).
//
// Thread safety: pure functions.
#ifndef BLINDSPOT_CLIENT_POINT_CLOUD_IO_H_
#define BLINDSPOT_CLIENT_POINT_CLOUD_IO_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace blindspot {

// The points of a PLY file's contents (the whole file, header included).
absl::StatusOr<std::vector<float>> ParsePlyPoints(absl::string_view contents);

// The points of an xyz file's contents.
absl::StatusOr<std::vector<float>> ParseXyzPoints(absl::string_view contents);

// Reads `path` and parses it by its extension: ".ply" or ".xyz" (any case);
// other extensions are INVALID_ARGUMENT, an unreadable file NOT_FOUND.
// Messages start with the path.
absl::StatusOr<std::vector<float>> ReadPointCloudFile(const std::string& path);

}  // namespace blindspot

#endif  // BLINDSPOT_CLIENT_POINT_CLOUD_IO_H_
