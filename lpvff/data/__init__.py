"""Records and their files: the one Record type, readers and writers, the fault screen, the measured data sets (finding and fetching them) and the robot recordings.

Modules: datasets, faults, io, robot.
"""
