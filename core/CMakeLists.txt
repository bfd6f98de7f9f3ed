# core/: the method, with no gRPC in it. One static library per folder so the
# one-way dependencies of docs/DESIGN.md are enforced by the link graph.
add_subdirectory(map)
add_subdirectory(trajectory)
add_subdirectory(initial)
add_subdirectory(occlusion)
add_subdirectory(session)
add_subdirectory(sim)
