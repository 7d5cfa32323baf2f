# The paper's camera (Camera-based tracking): Basler Ace 5 MP x 60 FPS monochrome, 2592 x 2048 pixels of 3.45 um,
# behind a Ricoh 6 mm lens [paper]. K from the lens and the pixel pitch (f = 6 mm / 3.45 um = 1739 px), principal
# point at the centre; distortion: a wide-angle lens's [chosen]. Replace by `hexapod-track calibrate-camera` output.
K: [[1739.13, 0.0, 1295.5], [0.0, 1739.13, 1023.5], [0.0, 0.0, 1.0]]
dist: [-0.12, 0.05, 0.0005, -0.0003, 0.0]
size: [2592, 2048]
