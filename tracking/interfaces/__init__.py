"""The ways in: the command line, the dm_control suite and the Gymnasium environments."""
