# One measurement of roomhear's array: the room impulse responses of its microphones, deconvolved
# from the loudspeaker's sweep, with the arm state they were recorded at.
std_msgs/Header header            # frame_id: base_link (the loudspeaker at its origin)
float64 sample_rate               # Hz
float64 t0                        # s: the time of the first sample after the sweep's emission
uint32 averages                   # sweeps averaged into these responses
geometry_msgs/Point[] microphones # where each microphone was, in base_link (z: 0, the array's plane)
uint32 samples_per_microphone
float32[] samples                 # row-major: microphone after microphone
float64 turret                    # rad: the arms' rotation
float64[] extensions              # m: each arm's extension, microphone k on arm k
