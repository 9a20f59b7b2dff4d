"""Writers: atomic files, images, COCO, manifest. They take plain data, never the live scene."""
