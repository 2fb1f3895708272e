"""Video in: one interface over USB capture, video files, image folders and the SITL stream."""
from .sources import (Frame, FrameSource, FolderSource, SitlSource, UsbSource, VideoFileSource,
                      open_source)

__all__ = ["Frame", "FrameSource", "FolderSource", "SitlSource", "UsbSource", "VideoFileSource",
           "open_source"]
