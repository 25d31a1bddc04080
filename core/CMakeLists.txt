# headway_core: the algorithms and file I/O. Never includes or links gRPC.
add_library(headway_core STATIC
  dsp/elliptic.cc
  eval/accuracy.cc
  eval/suite_ilc.cc
  eval/suite_inria.cc
  eval/suite_ipin.cc
  eval/suite_oxford.cc
  eval/suite_sim.cc
  eval/locate.cc
  eval/metrics.cc
  calib/mag_calibration.cc
  calib/online_mag_calibration.cc
  pedestrian/carrying_mode_classifier.cc
  eval/plot.cc
  eval/positioning.cc
  filter/baselines.cc
  filter/beacon_fix.cc
  filter/filter.cc
  filter/mpf.cc
  rank_select.cc
  pipeline/mode_change_resolver.cc
  pipeline/pipeline.cc
  pipeline/step_heading.cc
  radio/beacon_model.cc
  radio/radio_map.cc
  radio/ipin_survey.cc
  radio/survey.cc
  state_io.cc
  pedestrian/madgwick_ahrs.cc
  map/extraction.cc
  map/floor_map.cc
  map/geo.cc
  map/geometry2d.cc
  map/path_constraint.cc
  map/wall_index.cc
  pedestrian/mode_change.cc
  pedestrian/barometric_floor.cc
  pedestrian/eskf_ahrs.cc
  pedestrian/heading_estimator.cc
  pedestrian/walking_direction.cc
  io/hwlog.cc
  io/ilc_floor.cc
  io/ilc_reader.cc
  io/image.cc
  io/imdf.cc
  io/inria_reader.cc
  io/ipin_reader.cc
  io/files.cc
  io/json.cc
  io/line_reader.cc
  io/log_source.cc
  io/oxford_reader.cc
  io/proto_convert.cc
  io/yaml.cc
  io/sensor_stream.cc
  pedestrian/step_counter.cc
  pedestrian/step_detector.cc
  pedestrian/step_length.cc
  sim/office.cc
  sim/simulator.cc
  types.cc
)
# The particle loops are written to vectorise; GCC's -O2 "very cheap" cost
# model declines them (it will not version a loop for its trip count).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  set_source_files_properties(filter/mpf.cc PROPERTIES COMPILE_OPTIONS -fvect-cost-model=dynamic)
endif()
target_include_directories(headway_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(headway_core
  PUBLIC
    headway_proto
    Eigen3::Eigen
    absl::status
    absl::statusor
    absl::flat_hash_set
    absl::strings
    absl::str_format
    opencv_core
    opencv_imgproc
    opencv_imgcodecs
    opencv_ml
  PRIVATE
    yaml-cpp
)
# The shipped carrying-mode model (headway train-modes writes it); installs
# (the container image) point this at where they put it.
set(HEADWAY_MODE_MODEL_PATH "${PROJECT_SOURCE_DIR}/core/models/carrying_modes.yml.gz"
    CACHE FILEPATH "the carrying-mode model headwayd and headway load by default")
target_compile_definitions(headway_core PRIVATE
  HEADWAY_MODE_MODEL_PATH="${HEADWAY_MODE_MODEL_PATH}")
headway_target_warnings(headway_core)
