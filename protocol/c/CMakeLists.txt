# The ferhal protocol v1 codec as a CMake target: add_subdirectory(path/to/protocol/c) and
# target_link_libraries(your_firmware PRIVATE ferhal_proto). Option FERHAL_NO_FRAMES leaves
# frame messages (kind 2) out, for a board that only takes expressions and sends statuses.
cmake_minimum_required(VERSION 3.13)
project(ferhal_proto VERSION 1.0 LANGUAGES C)

option(FERHAL_NO_FRAMES "leave frame messages (kind 2) out of the codec" OFF)

add_library(ferhal_proto STATIC ferhal_proto.c)
add_library(ferhal::proto ALIAS ferhal_proto)
target_include_directories(ferhal_proto PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
set_target_properties(ferhal_proto PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(ferhal_proto PRIVATE -Wall -Wextra -Werror -pedantic)
endif()
if(FERHAL_NO_FRAMES)
    target_compile_definitions(ferhal_proto PUBLIC FERHAL_NO_FRAMES)
endif()
