<?xml version="1.0" encoding="utf-8"?>
<!-- The monitor moved off axis (centre at x = +300 mm, y = +180 mm at 1.2 m) so that it covers the
     outer field up to the film's corner (~26 deg), where the thin-plate lens' PSF is widest. The part
     of the panel outside the camera's view is not built (frustum culling, see capture.json). -->
<scene version="3.0.0">
    <default name="display_x" value="300"/>
    <default name="display_y" value="180"/>
    <default name="out" value="out/lcd_offaxis"/>
    <include filename="lcd.xml"/>
</scene>
