projector_type: TransverseMercator
vertical_datum: WGS84
map_origin:
  latitude: 58.3860000000
  longitude: 26.7300000000
  altitude: 0.0
