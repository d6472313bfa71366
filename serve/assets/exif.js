// Reads the GPS position from a JPEG's EXIF (APP1 "Exif\0\0", TIFF header, IFD0 → GPS IFD): latitude and
// longitude in degrees, or null. Only what the capture page needs; the server reads EXIF itself.
"use strict";
function exifGps(buffer) {
  const v = new DataView(buffer);
  if (v.byteLength < 4 || v.getUint16(0) !== 0xffd8) return null;
  let p = 2;
  while (p + 4 <= v.byteLength) {
    if (v.getUint8(p) !== 0xff) return null;
    const marker = v.getUint8(p + 1);
    const size = v.getUint16(p + 2);
    if (marker === 0xda || marker === 0xd9) return null; // scan data: no EXIF before it
    if (marker === 0xe1 && p + 10 <= v.byteLength && v.getUint32(p + 4) === 0x45786966) {
      return tiffGps(v, p + 10, Math.min(v.byteLength, p + 2 + size));
    }
    p += 2 + size;
  }
  return null;
}

function tiffGps(v, start, end) {
  if (start + 8 > end) return null;
  const little = v.getUint16(start) === 0x4949;
  const u16 = (o) => v.getUint16(start + o, little);
  const u32 = (o) => v.getUint32(start + o, little);
  const inside = (o, n) => start + o + n <= end;
  const entries = (ifd) => {
    if (!inside(ifd, 2)) return [];
    const n = u16(ifd);
    const out = [];
    for (let k = 0; k < n && inside(ifd + 2 + 12 * k, 12); k++) {
      const e = ifd + 2 + 12 * k;
      out.push({ tag: u16(e), type: u16(e + 2), count: u32(e + 4), value: e + 8 });
    }
    return out;
  };
  const gpsEntry = entries(u32(4)).find((e) => e.tag === 0x8825);
  if (!gpsEntry) return null;
  const gps = entries(u32(gpsEntry.value));
  const ref = (tag) => {
    const e = gps.find((g) => g.tag === tag);
    return e ? String.fromCharCode(v.getUint8(start + e.value)) : null;
  };
  const degrees = (tag) => {
    const e = gps.find((g) => g.tag === tag);
    if (!e || e.type !== 5 || e.count !== 3) return null;
    const at = u32(e.value);
    if (!inside(at, 24)) return null;
    const r = (k) => u32(at + 8 * k) / (u32(at + 8 * k + 4) || 1);
    return r(0) + r(1) / 60 + r(2) / 3600;
  };
  let lat = degrees(2), lon = degrees(4);
  if (lat === null || lon === null) return null;
  if (ref(1) === "S") lat = -lat;
  if (ref(3) === "W") lon = -lon;
  if (!(Math.abs(lat) <= 90 && Math.abs(lon) <= 180)) return null;
  return { lat, lon };
}
