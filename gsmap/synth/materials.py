"""Material ids (one per triangle) and the width of a material parameter row."""

ROAD, KERB, SIDEWALK, VERGE, FACADE, ROOF, BARK, FOLIAGE, METAL, SIGN, PAINT, GLASS, TYRE, CLOTH, SKIN, LAMP = range(16)
NAMES = ["road", "kerb", "sidewalk", "verge", "facade", "roof", "bark", "foliage", "metal", "sign", "paint",
         "glass", "tyre", "cloth", "skin", "lamp"]
PARAM_WIDTH = 16    # floats per parameter row; each material reads its own layout of a row
