"""The testbed: scenarios, reference files, the MuJoCo plant and the `testbed` command line."""
