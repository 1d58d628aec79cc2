"""Queue-aware eco-arrival/eco-departure planner, green windows and the DP benchmark."""
