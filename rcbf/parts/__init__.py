"""The parts of a run that sit between the maths and the run builder: unmodelled effects and remedies."""
