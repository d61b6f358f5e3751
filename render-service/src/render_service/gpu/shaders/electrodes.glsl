// Electrodes as opaque surfaces: contact spheres and shaft cylinders, nearest hit along a ray (raycast.frag.glsl).

// Nearest electrode hit (t >= 0) along the ray: contact spheres and shaft cylinders; -1 when none.
// ``colour`` gets the head-lit colour of the hit (diffuse: the surface facing the eye is brightest).
float hit_electrodes(vec3 o, vec3 d, out vec3 colour) {
    float best = 1e30;
    vec3 normal = vec3(0.0), base = vec3(0.0);
    for (int k = 0; k < MAX_CHUNKS; ++k) {
        if (k >= n_chunks) break;
        vec3 oc0 = o - chunk_bound[k].xyz;
        float b0 = dot(oc0, d);
        float c0 = dot(oc0, oc0) - chunk_bound[k].w * chunk_bound[k].w;
        if (b0 * b0 - c0 < 0.0 || (b0 > 0.0 && c0 > 0.0)) continue;  // misses the chunk, or it lies behind
        ivec4 r = chunk_range[k];
        for (int i = r.x; i < r.x + r.y; ++i) {
            vec3 oc = o - contact[i].xyz;
            float b = dot(oc, d);
            float c = dot(oc, oc) - contact[i].w * contact[i].w;
            float disc = b * b - c;
            if (disc < 0.0) continue;
            float t = -b - sqrt(disc);
            if (t < 0.0) t = -b + sqrt(disc);  // the eye inside a contact sees its far side
            if (t >= 0.0 && t < best) {
                best = t;
                normal = normalize(o + t * d - contact[i].xyz);
                vec4 c = contact_colour[i];
                base = dot(normal, -d) < c.w ? c.rgb * OUTLINE_SHADE : c.rgb;
            }
        }
        for (int i = r.z; i < r.z + r.w; ++i) {  // open cylinders: their ends lie inside the contacts
            vec3 a = shaft_start[i].xyz, ba = shaft_end[i] - a, oc = o - a;
            float rad = shaft_start[i].w;
            float baba = dot(ba, ba), bard = dot(ba, d), baoc = dot(ba, oc);
            float k2 = baba - bard * bard;
            if (k2 < 1e-9 * baba) continue;  // a ray along the axis sees only the end contacts
            float k1 = baba * dot(oc, d) - baoc * bard;
            float k0 = baba * dot(oc, oc) - baoc * baoc - rad * rad * baba;
            float h = k1 * k1 - k2 * k0;
            if (h < 0.0) continue;
            float t = (-k1 - sqrt(h)) / k2;
            float y = baoc + t * bard;
            if (t < 0.0 || y < 0.0 || y > baba || t >= best) continue;
            best = t;
            normal = (oc + t * d - ba * (y / baba)) / rad;
            base = shaft_colour;
        }
    }
    colour = base * (0.35 + 0.65 * max(dot(normal, -d), 0.0));
    return best < 1e30 ? best : -1.0;
}
