"""delfly_sim_bridge: textured-room simulator, MCAP replay and recording for delfly-ssl."""
