# A minimal application built against the installed knotcast package.
cmake_minimum_required(VERSION 3.22)
project(knotcast_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(knotcast REQUIRED)
add_executable(consumer main.cc)
target_link_libraries(consumer PRIVATE knotcast::codec knotcast::tracker knotcast::net)
