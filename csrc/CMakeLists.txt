# The optosphere C core as a static library, for firmware builds:
#
#     add_subdirectory(path/to/optosphere/csrc optosphere)
#     target_link_libraries(my_firmware PRIVATE optosphere)
#
# The configuration macros (docs/c-core.md, "Configuration") are cache variables here and
# reach every user of the library through its PUBLIC compile definitions, so that the
# library and the code that includes its headers agree on the struct sizes.
cmake_minimum_required(VERSION 3.13)
if(CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  project(optosphere_core C)
endif()

set(OSP_MAX_SENSORS 16 CACHE STRING "Largest number of sensors of a layout (1..32): sets the struct sizes")
set(OSP_MONITOR_MAX_WINDOW 64 CACHE STRING "Longest window test of the monitor, rows")
set(OSP_SP_FPU "" CACHE STRING
    "1: tuned for a single-precision FPU (fixed-point solve, float monitor statistics); 0: all double; empty: from __ARM_FP")

add_library(optosphere STATIC optosphere.c osp_monitor.c osp_batch.c)
target_include_directories(optosphere PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(optosphere PUBLIC OSP_MAX_SENSORS=${OSP_MAX_SENSORS}
                                             OSP_MONITOR_MAX_WINDOW=${OSP_MONITOR_MAX_WINDOW})
if(NOT OSP_SP_FPU STREQUAL "")
  target_compile_definitions(optosphere PUBLIC OSP_SP_FPU=${OSP_SP_FPU})
endif()
set_target_properties(optosphere PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(optosphere PRIVATE -Wall -Wextra -pedantic -Wshadow -Wconversion -Wdouble-promotion)
endif()
if(NOT MSVC)
  target_link_libraries(optosphere PUBLIC m)
endif()

# The link protocol's encoder and decoder (docs/link.md): a library of its own, since firmware
# that only streams frames needs nothing of the estimator.
set(OSP_LINK_MAX_SENSORS 32 CACHE STRING "Most sensors a link data frame carries here (1..255): sets the struct sizes")
add_library(optosphere_link STATIC osp_link.c)
target_include_directories(optosphere_link PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(optosphere_link PUBLIC OSP_LINK_MAX_SENSORS=${OSP_LINK_MAX_SENSORS})
set_target_properties(optosphere_link PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(optosphere_link PRIVATE -Wall -Wextra -pedantic -Wshadow -Wconversion -Wdouble-promotion)
endif()
