// Volume layers: each sampled through its own world→texture matrix, values mapped to world units,
// windowed and coloured through its row of the colormap texture. MAX_LAYERS, TABLE_SIZE and the other limits are
// #defines written by gpu/shaders.py from model/limits.py.
#ifndef N_LAYERS  // programs compiled for a known layer count unroll their layer loops (constant sampler indices)
#define N_LAYERS MAX_LAYERS
#endif

uniform int n_layers;
uniform sampler3D volume[MAX_LAYERS];
uniform mat4 world_to_tex[MAX_LAYERS];  // from the local world frame (world minus a reference point)
uniform vec2 value_map[MAX_LAYERS];     // world value = value_map.x * texel + value_map.y
uniform vec2 window_lo_width[MAX_LAYERS];
uniform float opacity[MAX_LAYERS];
uniform sampler2D colormaps;            // TABLE_SIZE × MAX_LAYERS RGBA, row i for layer i

// Where entry g·(TABLE_SIZE − 1) of layer i's row lies in a TABLE_SIZE × MAX_LAYERS table texture.
vec2 table_coord(float g, int i) {
    float n = float(TABLE_SIZE);
    return vec2(g * ((n - 1.0) / n) + 0.5 / n, (float(i) + 0.5) / float(MAX_LAYERS));
}

bool inside_unit(vec3 t) {
    return all(greaterThanEqual(t, vec3(0.0))) && all(lessThanEqual(t, vec3(1.0)));
}

// Composite every layer at one world point (local frame); layer 0 first, later layers over it.
vec3 layers_at(vec3 local_world) {
    vec3 colour = vec3(0.0);
    for (int i = 0; i < N_LAYERS; ++i) {
        if (i >= n_layers) break;
        vec3 t = (world_to_tex[i] * vec4(local_world, 1.0)).xyz;
        if (!inside_unit(t)) continue;
        float raw = texture(volume[i], t).r;
        if (isnan(raw)) continue;  // NaN voxels hold no data
        float value = value_map[i].x * raw + value_map[i].y;
        float g = clamp((value - window_lo_width[i].x) / window_lo_width[i].y, 0.0, 1.0);
        vec4 c = texture(colormaps, table_coord(g, i));
        colour = mix(colour, c.rgb, c.a * opacity[i]);
    }
    return colour;
}
