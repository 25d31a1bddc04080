# One executable per test file, mirroring the source tree (core/x.cc ->
# tests/core/x_test.cc), registered with ctest through gtest_discover_tests.
function(headway_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE headway_core GTest::gtest GTest::gtest_main GTest::gmock)
  target_compile_definitions(${name} PRIVATE HEADWAY_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  headway_target_warnings(${name})
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endfunction()

headway_test(files_test core/io/files_test.cc)
headway_test(line_reader_test core/io/line_reader_test.cc)
headway_test(ilc_reader_test core/io/ilc_reader_test.cc)
headway_test(ipin_reader_test core/io/ipin_reader_test.cc)
headway_test(imdf_test core/io/imdf_test.cc)
headway_test(inria_reader_test core/io/inria_reader_test.cc)
headway_test(oxford_reader_test core/io/oxford_reader_test.cc)
headway_test(hwlog_test core/io/hwlog_test.cc)
headway_test(proto_convert_test core/io/proto_convert_test.cc)
headway_test(garbage_input_test core/io/garbage_input_test.cc)
headway_test(sensor_stream_test core/io/sensor_stream_test.cc)
headway_test(simulator_test core/sim/simulator_test.cc)
headway_test(metrics_test core/eval/metrics_test.cc)
headway_test(accuracy_test core/eval/accuracy_test.cc)

# The binaries, end to end.
add_test(NAME cli_test
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/client/cli_test.sh
          $<TARGET_FILE:headway> $<TARGET_FILE:headwayd>)
set_tests_properties(cli_test PROPERTIES TIMEOUT 300)

headway_test(mag_calibration_test core/calib/mag_calibration_test.cc)
headway_test(online_mag_calibration_test core/calib/online_mag_calibration_test.cc)
headway_test(madgwick_ahrs_test core/pedestrian/madgwick_ahrs_test.cc)
headway_test(step_detector_test core/pedestrian/step_detector_test.cc)
headway_test(step_counter_test core/pedestrian/step_counter_test.cc)

add_test(NAME dsp_scipy_test
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/client/dsp_scipy_test.py $<TARGET_FILE:headway>)
set_tests_properties(dsp_scipy_test PROPERTIES SKIP_RETURN_CODE 77)
headway_test(elliptic_test core/dsp/elliptic_test.cc)
headway_test(heading_estimator_test core/pedestrian/heading_estimator_test.cc)
headway_test(walking_direction_test core/pedestrian/walking_direction_test.cc)
headway_test(carrying_mode_classifier_test core/pedestrian/carrying_mode_classifier_test.cc)
headway_test(step_length_test core/pedestrian/step_length_test.cc)
headway_test(mode_change_test core/pedestrian/mode_change_test.cc)
headway_test(geometry2d_test core/map/geometry2d_test.cc)
headway_test(floor_map_test core/map/floor_map_test.cc)
headway_test(extraction_test core/map/extraction_test.cc)
headway_test(geo_test core/map/geo_test.cc)
headway_test(barometric_floor_test core/pedestrian/barometric_floor_test.cc)
headway_test(state_io_test core/state_io_test.cc)
headway_test(rng_test core/filter/rng_test.cc)
headway_test(beacon_fix_test core/filter/beacon_fix_test.cc)
headway_test(mpf_test core/filter/mpf_test.cc)
headway_test(rank_select_test core/rank_select_test.cc)
headway_test(baselines_test core/filter/baselines_test.cc)
headway_test(pipeline_test core/pipeline/pipeline_test.cc)
headway_test(radio_map_test core/radio/radio_map_test.cc)
headway_test(beacon_model_test core/radio/beacon_model_test.cc)
headway_test(step_heading_test core/pipeline/step_heading_test.cc)
headway_test(mode_change_resolver_test core/pipeline/mode_change_resolver_test.cc)

headway_test(cli_flags_test client/cli_flags_test.cc)
target_link_libraries(cli_flags_test PRIVATE headway_cli_flags)
# The server on loopback, with the real client.
headway_test(positioning_service_test server/positioning_service_test.cc)
target_link_libraries(positioning_service_test PRIVATE headway_server headway_client)
headway_test(hostile_clients_test server/hostile_clients_test.cc)
target_link_libraries(hostile_clients_test PRIVATE headway_server headway_client)
headway_test(session_store_test server/session_store_test.cc)
target_link_libraries(session_store_test PRIVATE headway_server)
# The shared store against a real redis-server the tests start on loopback.
headway_test(redis_store_test server/redis_store_test.cc)
target_link_libraries(redis_store_test PRIVATE headway_server)
headway_test(web_api_test server/web_api_test.cc)
target_link_libraries(web_api_test PRIVATE headway_server headway_client)
headway_test(replicas_test server/replicas_test.cc)
target_link_libraries(replicas_test PRIVATE headway_server headway_client)
headway_test(server_util_test server/server_util_test.cc)
target_link_libraries(server_util_test PRIVATE headway_server)

# The live map page in headless chromium (chromium-driver, python3-selenium).
add_test(NAME live_map_browser_test
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/client/live_map_browser_test.py
          $<TARGET_FILE:headway> $<TARGET_FILE:headwayd>)
set_tests_properties(live_map_browser_test PROPERTIES TIMEOUT 300
  ENVIRONMENT "HEADWAY_ARTIFACTS=${CMAKE_BINARY_DIR}/artifacts/live-map")

add_test(NAME python_client_test
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/client/python_client_test.py
          $<TARGET_FILE:headway> $<TARGET_FILE:headwayd>)
set_tests_properties(python_client_test PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300)
