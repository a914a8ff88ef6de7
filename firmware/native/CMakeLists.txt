# Native build of the PanoVine firmware logic: the simulated bus as a shared library (pv_sim, for Python via
# ctypes) and the C++ unit tests. Driven by panovine.firmware.build_native(); no PlatformIO needed.
#
#   cmake -S firmware/native -B build/firmware-native [-DPANOVINE_PROTOCOL_INCLUDE=<dir with panovine_protocol.h>]
#   cmake --build build/firmware-native
cmake_minimum_required(VERSION 3.16)
project(panovine_firmware_native CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

set(FIRMWARE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/..)
set(PANOVINE_PROTOCOL_INCLUDE ${FIRMWARE_DIR}/lib/panovine_protocol CACHE PATH
    "directory holding the generated panovine_protocol.h (another spec's header builds a firmware that speaks it)")
if(NOT EXISTS ${PANOVINE_PROTOCOL_INCLUDE}/panovine_protocol.h)
  message(FATAL_ERROR "PANOVINE_PROTOCOL_INCLUDE=${PANOVINE_PROTOCOL_INCLUDE} has no panovine_protocol.h")
endif()

set(NODE_DIR ${FIRMWARE_DIR}/lib/panovine_node/src)
file(GLOB NODE_SOURCES CONFIGURE_DEPENDS ${NODE_DIR}/*.cpp)
set(WARNINGS -Wall -Wextra -Wshadow -Werror)

add_library(panovine_node STATIC ${NODE_SOURCES})
target_include_directories(panovine_node PUBLIC ${NODE_DIR} ${PANOVINE_PROTOCOL_INCLUDE})
target_compile_options(panovine_node PRIVATE ${WARNINGS})
set_target_properties(panovine_node PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_library(pv_sim SHARED sim_bus.cpp pv_sim.cpp)
target_include_directories(pv_sim PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(pv_sim PRIVATE panovine_node)
target_compile_options(pv_sim PRIVATE ${WARNINGS})

# The Teensy 4 register code is plain C++ too: its pure parts (reset-cause decoding) are unit-tested here.
add_library(panovine_teensy4 STATIC ${FIRMWARE_DIR}/lib/panovine_teensy4/src/teensy4_registers.cpp)
target_include_directories(panovine_teensy4 PUBLIC ${FIRMWARE_DIR}/lib/panovine_teensy4/src ${PANOVINE_PROTOCOL_INCLUDE})
target_compile_options(panovine_teensy4 PRIVATE ${WARNINGS})

# C++ unit tests: one program per firmware/test/test_*/ folder (the PlatformIO layout), each printing
# "PASS name" / "FAIL name: why" lines and exiting non-zero on a failure.
file(GLOB TEST_DIRS LIST_DIRECTORIES true ${FIRMWARE_DIR}/test/test_*)
foreach(dir ${TEST_DIRS})
  if(IS_DIRECTORY ${dir})
    get_filename_component(name ${dir} NAME)
    file(GLOB test_sources CONFIGURE_DEPENDS ${dir}/*.cpp)
    add_executable(${name} ${test_sources})
    target_include_directories(${name} PRIVATE ${FIRMWARE_DIR}/test)
    target_link_libraries(${name} PRIVATE panovine_node panovine_teensy4)
    target_compile_options(${name} PRIVATE ${WARNINGS})
  endif()
endforeach()
