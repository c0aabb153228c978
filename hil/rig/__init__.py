"""The HIL rig: plant and VCU as CAN nodes, the runner (threads or processes, both clocks), VCU replay."""
