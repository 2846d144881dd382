"""One entry point per co-simulation process (world, leader, follower, logger)."""
