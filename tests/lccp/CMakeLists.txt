# PCL's supervoxels + LCCP, the seed paper's segmentation, as a command the perception
# bench runs on the same cloud as stiction's own (tests/lccp/README.md).
cmake_minimum_required(VERSION 3.16)
project(stiction-lccp C CXX)
set(CMAKE_CXX_STANDARD 17)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
find_package(PCL 1.10 REQUIRED COMPONENTS common segmentation)
add_executable(lccp lccp.cpp)
target_include_directories(lccp PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(lccp PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(lccp ${PCL_LIBRARIES})
