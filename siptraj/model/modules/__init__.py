"""The modules of SIPTraj, one file each (see docs/siptraj.md for the mapping to the paper)."""
