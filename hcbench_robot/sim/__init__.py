"""`hcbench robot-sim`: a reference robot agent driving a kinematic carton-task simulation."""
