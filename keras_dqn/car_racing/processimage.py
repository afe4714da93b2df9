"""Report 003's `processimage`: a 96x96 RGB CarRacing frame to one grey uint8 channel with the
grass turned white and, black, either the bar at the bottom (score digits, speed, ABS, steering
and gyroscope indicators: the bottom 12 rows) or only the score digits (the report's "black
square on the bottom left corner"), the indicators kept."""
import numpy as np

LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # ITU-R 601, as PIL's "L"
BAR_ROWS = slice(84, 96)  # CarRacing draws its indicator bar in the 96x96 frame's last 12 rows
# The digits fill columns 1-9 of the bar; the speed indicator starts at column 12.
SCORE_BOX = (BAR_ROWS, slice(0, 11))
MASKS = {"bar": BAR_ROWS, "score": SCORE_BOX}


def grass_mask(frame):
    """Grass pixels: both of CarRacing's greens (102,204,102) and (102,230,102), and their
    anti-aliased edges, are green well above red and blue; road, kerbs and car are not."""
    red, green, blue = (frame[..., c].astype(np.int16) for c in range(3))
    return (green - red > 50) & (green - blue > 50)


def processimage(frame, mask="bar"):
    grey = (frame.astype(np.float32) @ LUMA).astype(np.uint8)
    grey[grass_mask(frame)] = 255
    grey[MASKS[mask]] = 0
    return grey
