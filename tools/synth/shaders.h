// GLSL ES 3.00 sources of the renderer's three programs: objects (instanced meshes, lit per vertex),
// ground (terrain and road, the same but with per-pixel sun shadows) and sky (gradient, sun, clouds,
// drawn last where nothing else is). Lighting is per vertex and the fragment work is one texture
// fetch, because llvmpipe's throughput is in fragments.
#pragma once

namespace retrace::tools::synth::shaders {

inline constexpr const char* kSceneVertex = R"glsl(
precision highp float;
layout(location = 0) in vec3 a_pos;
layout(location = 1) in vec3 a_normal;
layout(location = 2) in vec2 a_uv;
layout(location = 3) in vec4 a_color;     // rgb albedo x2, a: ground-shadow receive
layout(location = 4) in vec2 a_material;  // texture layer (negative: emissive), wrap
layout(location = 5) in vec4 i_pos_yaw;
layout(location = 6) in vec4 i_scale;     // xy scale, z scale, cos(yaw), sin(yaw)
layout(location = 7) in vec4 i_tint;      // rgb x2, a: ambient occlusion
layout(location = 8) in vec4 i_light;     // r: sun light reaching the instance's foot (ground shadow)
uniform mat4 u_view_proj;
uniform vec3 u_eye;
uniform vec3 u_sun_dir;
uniform vec3 u_sun_color;
uniform vec3 u_sky_ambient;
uniform vec3 u_ground_ambient;
uniform vec3 u_fog_color;
uniform float u_fog_density;
uniform float u_far;
uniform vec4 u_shadow_map;  // origin xy, 1 / size xy
uniform highp sampler2D u_shadow;
uniform vec3 u_look;  // the pass's wetness, snow, autumn (0 each: untouched)
// Few varyings: llvmpipe interpolates each one for every fragment. Fog is folded in here:
// colour = texture * light + fog_add.
out vec3 v_uvl;
out vec3 v_fog_add;
#ifdef GROUND
out vec3 v_ambient;
out vec3 v_sun;
out vec2 v_shadow_uv;
#else
out vec3 v_light;
#endif
void main() {
  float c = i_scale.z, s = i_scale.w;
  vec3 scale = vec3(i_scale.x, i_scale.x, i_scale.y);
  vec3 p = a_pos * scale;
  vec3 wp = vec3(c * p.x - s * p.y, s * p.x + c * p.y, p.z) + i_pos_yaw.xyz;
  vec3 n = a_normal / scale;
  n = normalize(vec3(c * n.x - s * n.y, s * n.x + c * n.y, n.z));
  gl_Position = u_view_proj * vec4(wp, 1.0);
  vec3 albedo = a_color.rgb * i_tint.rgb * 4.0;
#ifndef GROUND
  if (u_look.y > 0.0) albedo = mix(albedo, vec3(1.6), u_look.y * smoothstep(0.2, 0.8, n.z));  // snow on top
#endif
  v_uvl = vec3(a_uv, abs(a_material.x));
  float wrap = a_material.y;
  float direct = clamp((dot(n, u_sun_dir) + wrap) / (1.0 + wrap), 0.0, 1.0);
  vec3 ambient = albedo * mix(u_ground_ambient, u_sky_ambient, 0.5 + 0.5 * n.z) * i_tint.a;
  vec3 sun = albedo * u_sun_color * direct;
  float d = length(wp - u_eye);
  float fog = exp(-u_fog_density * d) * (1.0 - smoothstep(0.8 * u_far, u_far, d));
  v_fog_add = u_fog_color * (1.0 - fog);
#ifdef GROUND
  v_ambient = ambient * fog;
  v_sun = sun * fog;
  v_shadow_uv = (wp.xy - u_shadow_map.xy) * u_shadow_map.zw;
#else
  v_light = (ambient + sun * mix(1.0, i_light.r, a_color.a)) * fog;
  if (a_material.x < 0.0) {
    // Emissive (the test markers): the plain white layer times a light so bright that the tone
    // curve saturates, so the marker colour comes out exactly, whatever the sun, fog or exposure.
    v_light = min(albedo, vec3(1.0)) * 1000.0;
    v_fog_add = vec3(0.0);
  }
#endif
}
)glsl";

inline constexpr const char* kSceneFragment = R"glsl(
precision highp float;
precision highp sampler2DArray;
uniform sampler2DArray u_textures;
uniform highp sampler2D u_shadow;
uniform float u_exposure;
#ifdef GROUND
uniform highp sampler2D u_clouds;  // tiling fbm noise, reused as the ground's detail source
uniform vec4 u_shadow_map;
uniform float u_ground_detail;
#endif
uniform vec3 u_look;  // the pass's wetness, snow, autumn
in vec3 v_uvl;
in vec3 v_fog_add;
#ifdef GROUND
in vec3 v_ambient;
in vec3 v_sun;
in vec2 v_shadow_uv;
#else
in vec3 v_light;
#endif
out vec4 o_color;
void main() {
  vec3 albedo = texture(u_textures, v_uvl).rgb;
#ifdef GROUND
  // World position from the shadow-map coordinate.
  vec2 wp = v_shadow_uv / u_shadow_map.zw + u_shadow_map.xy;
  if (u_ground_detail > 0.0) {
    // Two samples of the noise, 9.7 m and 2.3 m per tile, the second turned by 37 deg: their sum
    // never repeats over a run (the road texture's tile is 8 m), so no two stretches of road look
    // the same.
    float coarse = texture(u_clouds, wp * (1.0 / 9.7)).r;
    float fine = texture(u_clouds, mat2(0.7986, 0.6018, -0.6018, 0.7986) * wp * (1.0 / 2.3) + 0.31).r;
    float n = 1.6 * (coarse - 0.5) + 0.9 * (fine - 0.5);
    albedo *= 1.0 + u_ground_detail * clamp(n, -0.6, 0.6);
  }
  if (u_look.x > 0.0) albedo *= 1.0 - 0.45 * u_look.x;  // wet gravel and soil are darker
  if (u_look.y > 0.0) {
    // Snow in patches (6.1 m noise tiles) that grow with the pass's snow until they cover it all.
    float n = texture(u_clouds, wp * (1.0 / 6.1) + 0.57).r;
    albedo = mix(albedo, vec3(0.92, 0.94, 0.97), smoothstep(1.0 - u_look.y - 0.08, 1.0 - u_look.y + 0.08, n));
  }
  vec3 color = albedo * (v_ambient + v_sun * texture(u_shadow, v_shadow_uv).r) + v_fog_add;
#else
  if (u_look.z > 0.0) {
    // Autumn: green foliage turns yellow-orange, the more the greener it was.
    float green = clamp((albedo.g - max(albedo.r, albedo.b)) * 6.0, 0.0, 1.0);
    albedo = mix(albedo, vec3(albedo.g * 1.35, albedo.g * 0.85, albedo.b * 0.4), u_look.z * green);
  }
  vec3 color = albedo * v_light + v_fog_add;
#endif
  // A soft shoulder: sunlit birch bark and bright sky saturate gently instead of clipping.
  o_color = vec4(vec3(1.0) - exp(-color * u_exposure * 1.7), 1.0);
}
)glsl";

inline constexpr const char* kSkyVertex = R"glsl(
precision highp float;
out vec2 v_ndc;
void main() {
  // One triangle covering the screen, at the far plane (depth 1).
  vec2 p = vec2(gl_VertexID == 1 ? 3.0 : -1.0, gl_VertexID == 2 ? 3.0 : -1.0);
  v_ndc = p;
  gl_Position = vec4(p, 1.0, 1.0);
}
)glsl";

inline constexpr const char* kSkyFragment = R"glsl(
precision highp float;
uniform mat3 u_eye_to_world;
uniform vec4 u_projection;  // P00, P11, P02, P12
uniform vec3 u_sun_dir;
uniform vec3 u_sun_color;
uniform vec3 u_zenith;
uniform vec3 u_fog_color;
uniform float u_cloud_cover;
uniform vec2 u_cloud_offset;
uniform float u_exposure;
uniform highp sampler2D u_clouds;
in vec2 v_ndc;
out vec4 o_color;
void main() {
  vec3 eye = vec3((v_ndc.x + u_projection.z) / u_projection.x, (v_ndc.y + u_projection.w) / u_projection.y, -1.0);
  vec3 dir = normalize(u_eye_to_world * eye);
  float el = dir.z;
  vec3 sky = mix(u_fog_color, u_zenith, sqrt(clamp(el, 0.0, 1.0)));
  float sd = max(dot(dir, u_sun_dir), 0.0);
  sky += u_sun_color * (0.22 * pow(sd, 6.0) + 0.35 * pow(sd, 60.0));
  if (el > 0.0) {
    vec2 uv = dir.xy / (el + 0.12) * 0.18 + u_cloud_offset;
    float density = texture(u_clouds, uv).r;
    float cover = smoothstep(1.0 - u_cloud_cover, 1.25 - u_cloud_cover, density) * smoothstep(0.0, 0.12, el);
    vec3 cloud = mix(vec3(0.62, 0.64, 0.68), vec3(1.0, 0.98, 0.95), clamp(density * 1.4 - 0.2 + 0.4 * sd, 0.0, 1.0));
    sky = mix(sky, cloud, cover * 0.92);
  }
  if (sd > 0.99996) sky = vec3(6.0);
  sky = mix(u_fog_color * 0.9, sky, smoothstep(-0.03, 0.02, el));
  o_color = vec4(vec3(1.0) - exp(-sky * u_exposure * 1.7), 1.0);
}
)glsl";

}  // namespace retrace::tools::synth::shaders
