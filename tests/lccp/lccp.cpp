// PCL's supervoxel clustering followed by LCCP (locally convex connected patches), the
// segmentation of the seed paper, at the parameters of PCL's own example
// (examples/segmentation/example_lccp_segmentation.cpp) unless given.
//
//   lccp IN OUT [voxel_m seed_m concavity_deg smoothness min_segment sanity]
//
// IN: little-endian u32 n, then n points of three f32 (x, y, z, metres). OUT: n u32 labels
// in the input's order (0 = no segment). Prints one line to stdout:
//   points P supervoxels V segments S supervoxels_ms A lccp_ms B
// with the times of the two stages alone (reading and writing excluded), one thread.
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/segmentation/lccp_segmentation.h>
#include <pcl/segmentation/supervoxel_clustering.h>

using Point = pcl::PointXYZRGBA;
using Clock = std::chrono::steady_clock;

static double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

static int fail(const std::string& why) {
  std::cerr << "lccp: " << why << "\n";
  return 2;
}

int main(int argc, char** argv) {
  if (argc != 3 && argc != 9) {
    return fail("usage: lccp IN OUT [voxel_m seed_m concavity_deg smoothness min_segment sanity]");
  }
  // PCL's example: voxel 0.0075 m, seed 0.03 m, colour 0, space 1, normal 4; LCCP concavity
  // tolerance 10°, smoothness check 0.1, no sanity check, no extended convexity, no minimum
  // segment size (in supervoxels: smaller segments merge into their largest neighbour).
  float voxel = 0.0075f, seed = 0.03f, concavity = 10.0f, smoothness = 0.1f;
  unsigned long min_segment = 0;
  bool sanity = false;
  if (argc == 9) {
    voxel = std::strtof(argv[3], nullptr);
    seed = std::strtof(argv[4], nullptr);
    concavity = std::strtof(argv[5], nullptr);
    smoothness = std::strtof(argv[6], nullptr);
    min_segment = std::strtoul(argv[7], nullptr, 10);
    sanity = std::string(argv[8]) == "1";
    if (!(voxel > 0 && seed > voxel && concavity > 0 && smoothness >= 0)) {
      return fail("want voxel_m > 0, seed_m > voxel_m, concavity_deg > 0, smoothness >= 0");
    }
  }
  std::ifstream in(argv[1], std::ios::binary);
  if (!in) return fail(std::string("cannot open ") + argv[1]);
  uint32_t n = 0;
  in.read(reinterpret_cast<char*>(&n), 4);
  std::vector<float> xyz(3 * static_cast<size_t>(n));
  in.read(reinterpret_cast<char*>(xyz.data()), static_cast<std::streamsize>(xyz.size() * 4));
  if (!in || n == 0) return fail(std::string(argv[1]) + ": not a count and that many points");
  pcl::PointCloud<Point>::Ptr cloud(new pcl::PointCloud<Point>);
  cloud->resize(n);
  for (size_t i = 0; i < n; ++i) {
    Point& p = (*cloud)[i];
    p.x = xyz[3 * i];
    p.y = xyz[3 * i + 1];
    p.z = xyz[3 * i + 2];
    p.r = p.g = p.b = 128;
    p.a = 255;
  }

  auto t0 = Clock::now();
  pcl::SupervoxelClustering<Point> super(voxel, seed);
  super.setUseSingleCameraTransform(false);
  super.setInputCloud(cloud);
  super.setColorImportance(0.0f);
  super.setSpatialImportance(1.0f);
  super.setNormalImportance(4.0f);
  std::map<uint32_t, pcl::Supervoxel<Point>::Ptr> clusters;
  super.extract(clusters);
  std::multimap<uint32_t, uint32_t> adjacency;
  super.getSupervoxelAdjacency(adjacency);
  const double supervoxels_ms = ms_since(t0);

  auto t1 = Clock::now();
  pcl::LCCPSegmentation<Point> lccp;
  lccp.setConcavityToleranceThreshold(concavity);
  lccp.setSanityCheck(sanity);
  lccp.setSmoothnessCheck(true, voxel, seed, smoothness);
  lccp.setKFactor(0);
  lccp.setInputSupervoxels(clusters, adjacency);
  lccp.setMinSegmentSize(static_cast<uint32_t>(min_segment));
  lccp.segment();
  pcl::PointCloud<pcl::PointXYZL>::Ptr labelled = super.getLabeledCloud();
  lccp.relabelCloud(*labelled);
  const double lccp_ms = ms_since(t1);

  if (labelled->size() != n) return fail("the labelled cloud lost points");
  std::vector<uint32_t> labels(n);
  std::set<uint32_t> segments;
  for (size_t i = 0; i < n; ++i) {
    labels[i] = (*labelled)[i].label;
    if (labels[i] != 0) segments.insert(labels[i]);
  }
  std::ofstream out(argv[2], std::ios::binary);
  out.write(reinterpret_cast<const char*>(labels.data()),
            static_cast<std::streamsize>(labels.size() * 4));
  if (!out) return fail(std::string("cannot write ") + argv[2]);
  std::printf("points %u supervoxels %zu segments %zu supervoxels_ms %.3f lccp_ms %.3f\n", n,
              clusters.size(), segments.size(), supervoxels_ms, lccp_ms);
  return 0;
}
