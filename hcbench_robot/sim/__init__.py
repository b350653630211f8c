"""A reference robot agent driving a kinematic carton-task simulation (`hcbench-robot sim`)."""
