"""siptraj: the map-free SIPTraj predictor (in progress, see the issues)."""
