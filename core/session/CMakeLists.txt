add_library(blindspot_session vehicle_session.cc)
    target_include_directories(blindspot_session PUBLIC ${PROJECT_SOURCE_DIR})
        target_link_libraries(
            blindspot_session PUBLIC blindspot_occlusion blindspot_initial
                blindspot_map blindspot_trajectory
                    absl::status absl::statusor absl::strings absl::str_format)
