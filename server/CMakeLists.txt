find_package(OpenSSL REQUIRED)  # SHA-256 for snapshot file names
find_package(PkgConfig REQUIRED)
pkg_check_modules(HIREDIS REQUIRED IMPORTED_TARGET hiredis)  # the shared session store
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)  # --http_listen

# headway_api: headway.v1 API messages <-> core types, for the server and
# the clients.
add_library(headway_api STATIC api_convert.cc)
target_include_directories(headway_api PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(headway_api PUBLIC headway_core headway_grpc absl::strings)
headway_target_warnings(headway_api)

# The live map page's files, compiled in (cmake/embed_web.cmake).
set(HEADWAY_WEB_FILES ${CMAKE_CURRENT_SOURCE_DIR}/web/index.html
  ${CMAKE_CURRENT_SOURCE_DIR}/web/app.js ${CMAKE_CURRENT_SOURCE_DIR}/web/style.css)
add_custom_command(
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cc
  COMMAND ${CMAKE_COMMAND} -DSRC=${CMAKE_CURRENT_SOURCE_DIR}/web
          -DOUT=${CMAKE_CURRENT_BINARY_DIR}/web_assets.cc -P ${PROJECT_SOURCE_DIR}/cmake/embed_web.cmake
  DEPENDS ${HEADWAY_WEB_FILES} ${PROJECT_SOURCE_DIR}/cmake/embed_web.cmake
  COMMENT "embedding the live map page")

# headway_server: the Positioning service (transport around core's Pipeline).
add_library(headway_server STATIC
  auth.cc
  http_listener.cc
  log.cc
  options_file.cc
  positioning_service.cc
  redis_store.cc
  service_stats.cc
  transport.cc
  session_registry.cc
  session_store.cc
  track_reactor.cc
  web_api.cc
  ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cc
)
target_include_directories(headway_server PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(headway_server PUBLIC headway_api headway_core headway_grpc gRPC::grpc++
  absl::strings absl::str_format absl::time OpenSSL::Crypto PkgConfig::HIREDIS PkgConfig::HTTPLIB)
headway_target_warnings(headway_server)

add_executable(headwayd headwayd_main.cc)
target_link_libraries(headwayd PRIVATE
  headway_server
  gRPC::grpc++
  gRPC::grpc++_reflection
  absl::flags
  absl::flags_parse
  absl::flags_reflection
  absl::flags_usage
  absl::synchronization
)
headway_target_warnings(headwayd)
