kind: none
decimate: 1            # used by the simulator / recorders when another kind is chosen
