"""delfly_sim_bridge: textured-room simulator, bag replay and MCAP recording for delfly-ssl.

Executables (lib/delfly_sim_bridge): `sim_node`, `replay_node`, `record_node` (all end
with status 0 on SIGINT/SIGTERM; record_node closes its bag first, see `process.run_node`)
and `make_sample_bag`.

Repairing a killed recording: a recorder that died without closing its bag (SIGKILL,
power loss) leaves an MCAP file without summary, a bad disk or copy leaves damaged chunks;
replay_node and `bag.BagReader` read every intact chunk (`bag.mcap_scan`: CRCs checked, a
damaged chunk skipped and counted), but rosbags, `ros2 bag` and Foxglove need a complete
file. Make one with

    python -m delfly_sim_bridge.bag.repair DAMAGED_BAG OUTPUT_BAG

which copies every readable message (topics, types, recorded schemas, log times) into a new
bag and prints the messages recovered per topic and where the damage was. `bag.BagReader`
also reads rosbag2's sqlite3 storage and zstd file- or message-compressed bags (rosbags'
sqlite3 reader; metadata.yaml's storage_identifier decides), so repair converts those too.
"""
